/* Host test driver of mbrl_core (built by tests/hardware/test_firmware.py with gcc).
 * stdin, one line per event:  "P <now_ms> <hex payload>"  or  "O <now_ms>"
 * stdout per P: "R <rc> <seq> <flags-latched>"; per O: "O <m1> <m2> <m3> <m4>"; per D (decode
 * only): "D <rc> <m1> <m2> <m3> <m4> <seq> <flags>" for "D <hex payload>"; per K (log packing):
 * "K <word>" for "K <m1> <m2> <m3> <m4>" (mbrl_pack_pwm_hi, the word logged as mbrl.pwm).
 */
#include <stdio.h>
#include <string.h>

#include "mbrl_core.h"

static size_t parse_hex(const char *s, uint8_t *out, size_t cap)
{
  size_t n = 0;
  unsigned v;
  while (n < cap && sscanf(s, "%2x", &v) == 1) {
    out[n++] = (uint8_t)v;
    s += 2;
  }
  return n;
}

int main(void)
{
  mbrl_core_t core;
  mbrl_core_init(&core, MBRL_WATCHDOG_MS_DEFAULT);
  char line[256], hex[128];
  unsigned long now;
  uint8_t buf[64];
  while (fgets(line, sizeof line, stdin)) {
    if (line[0] == 'P' && sscanf(line, "P %lu %127s", &now, hex) == 2) {
      size_t n = parse_hex(hex, buf, sizeof buf);
      int rc = mbrl_core_on_packet(&core, buf, n, (uint32_t)now);
      printf("R %d %u %u\n", rc, core.seq, core.latched);
    } else if (line[0] == 'O' && sscanf(line, "O %lu", &now) == 1) {
      uint16_t out[4];
      mbrl_core_output(&core, (uint32_t)now, out);
      printf("O %u %u %u %u\n", out[0], out[1], out[2], out[3]);
    } else if (line[0] == 'D' && sscanf(line, "D %127s", hex) == 1) {
      mbrl_command_t c;
      memset(&c, 0, sizeof c);
      size_t n = parse_hex(hex, buf, sizeof buf);
      int rc = mbrl_decode_command(buf, n, &c);
      printf("D %d %u %u %u %u %u %u\n", rc, c.pwm[0], c.pwm[1], c.pwm[2], c.pwm[3], c.seq, c.flags);
    } else if (line[0] == 'K') {
      unsigned m[4];
      if (sscanf(line, "K %u %u %u %u", &m[0], &m[1], &m[2], &m[3]) == 4) {
        uint16_t pwm[4] = {(uint16_t)m[0], (uint16_t)m[1], (uint16_t)m[2], (uint16_t)m[3]};
        printf("K %lu\n", (unsigned long)mbrl_pack_pwm_hi(pwm));
      }
    }
  }
  return 0;
}
