/* See mbrl_core.h. Pure C99, no firmware dependencies. */
#include "mbrl_core.h"

void mbrl_core_init(mbrl_core_t *core, uint16_t wd_ms)
{
  for (int i = 0; i < 4; i++) {
    core->pwm[i] = 0;
  }
  core->seq = 0;
  core->last_ms = 0;
  core->have_cmd = 0;
  core->latched = 0;
  core->wd_ms = wd_ms;
  core->n_rejected = 0;
}

int mbrl_core_on_packet(mbrl_core_t *core, const uint8_t *data, size_t len, uint32_t now_ms)
{
  mbrl_command_t cmd;
  if (mbrl_decode_command(data, len, &cmd) != 0) {
    core->n_rejected++;
    return -1;
  }
  if (cmd.flags & MBRL_FLAG_START) {
    core->latched = 0;
  }
  if (cmd.flags & MBRL_FLAG_STOP) {
    core->latched = 1;
  }
  for (int i = 0; i < 4; i++) {
    core->pwm[i] = cmd.pwm[i];
  }
  core->seq = cmd.seq;
  core->last_ms = now_ms;
  core->have_cmd = 1;
  return 0;
}

void mbrl_core_output(const mbrl_core_t *core, uint32_t now_ms, uint16_t out[4])
{
  /* unsigned difference: correct across the 32-bit tick wrap */
  int stale = !core->have_cmd || (uint32_t)(now_ms - core->last_ms) > core->wd_ms;
  for (int i = 0; i < 4; i++) {
    out[i] = (core->latched || stale) ? 0 : core->pwm[i];
  }
}
