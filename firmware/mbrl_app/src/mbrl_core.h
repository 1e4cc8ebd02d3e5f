/* mbrl_core: the firmware app's packet handling, STOP latch and watchdog, free of FreeRTOS so it
 * compiles and is tested on the host (tests/hardware/test_firmware.py builds it with gcc).
 *
 * Motors follow the last command while it is younger than the watchdog and no STOP latched them;
 * otherwise they are zero. A packet with the START flag clears the latch (host: begin_flight).
 */
#ifndef MBRL_CORE_H
#define MBRL_CORE_H

#include <stdint.h>
#include <stddef.h>

#include "mbrl_packet.h"

typedef struct {
  uint16_t pwm[4];     /* last commanded PWMs */
  uint16_t seq;        /* id of the last accepted command (echoed as mbrl.seq) */
  uint32_t last_ms;    /* tick of the last accepted command */
  uint8_t have_cmd;    /* a command arrived since init */
  uint8_t latched;     /* STOP received and not yet cleared by START */
  uint16_t wd_ms;      /* watchdog: param mbrl.wdMs */
  uint32_t n_rejected; /* packets of the wrong length */
} mbrl_core_t;

void mbrl_core_init(mbrl_core_t *core, uint16_t wd_ms);

/* Handles one app-channel payload received at tick now_ms. Returns 0, or -1 if rejected. */
int mbrl_core_on_packet(mbrl_core_t *core, const uint8_t *data, size_t len, uint32_t now_ms);

/* The PWMs to apply at tick now_ms (zero when latched, stale or before any command). */
void mbrl_core_output(const mbrl_core_t *core, uint32_t now_ms, uint16_t out[4]);

#endif /* MBRL_CORE_H */
