/* mbrl_app: apply the mbrl_jax PWM packet on a Crazyflie 2.x (out-of-tree controller + app channel).
 *
 * appMain() receives the project's 7-byte packet on the app channel (CRTP port 13, channel 2;
 * layout in the generated mbrl_packet.h) and hands it to mbrl_core (STOP latch, watchdog). Each
 * accepted packet also refreshes a commander setpoint so the stock supervisor's setpoint watchdog
 * (500 ms level-out, 2 s free fall + lock) sees an active pilot.
 *
 * controllerOutOfTree() runs in the stabilizer loop and outputs the latest PWMs as normalized
 * motor forces (controlModeForce: pwm / 65535), so the stock power distribution, supervisor
 * (arming, tumble and crash checks, emergency stop) and motor drivers stay in charge of the
 * hardware. mbrl.seq / mbrl.pwm log what is applied at that tick, for the host's pairing.
 *
 * Built with CONFIG_CONTROLLER_OOT (app-config); select the controller at run time with the
 * param stabilizer.controller = ControllerTypeOot (its index is in your firmware's controller.h).
 * NOT compiled in this repository: only mbrl_core.c and mbrl_packet.h are (gcc, in
 * tests/hardware/test_firmware.py). See ../README.md.
 */
#include <stdbool.h>
#include <stdint.h>
#include <string.h>

#include "app.h"
#include "app_channel.h"
#include "commander.h"
#include "controller.h"
#include "FreeRTOS.h"
#include "log.h"
#include "param.h"
#include "task.h"

#define DEBUG_MODULE "MBRL"
#include "debug.h"

#include "mbrl_core.h"

static mbrl_core_t core;
static uint16_t logSeq;
static uint32_t logPwmHi;

static uint32_t nowMs(void)
{
  return T2M(xTaskGetTickCount());
}

static void keepCommanderAlive(void)
{
  static setpoint_t setpoint;
  memset(&setpoint, 0, sizeof(setpoint));
  setpoint.mode.x = modeDisable;
  setpoint.mode.y = modeDisable;
  setpoint.mode.z = modeDisable;
  setpoint.mode.roll = modeDisable;
  setpoint.mode.pitch = modeDisable;
  setpoint.mode.yaw = modeDisable;
  commanderSetSetpoint(&setpoint, COMMANDER_PRIORITY_EXTRX);
}

void appMain(void)
{
  uint8_t buf[APPCHANNEL_MTU];
  mbrl_core_init(&core, MBRL_WATCHDOG_MS_DEFAULT);
  DEBUG_PRINT("mbrl app ready (packet %d bytes, watchdog %d ms)\n", MBRL_COMMAND_SIZE,
              MBRL_WATCHDOG_MS_DEFAULT);
  while (1) {
    size_t n = appchannelReceivePacket(buf, sizeof(buf), 10);
    if (n > 0) {
      taskENTER_CRITICAL();
      int rc = mbrl_core_on_packet(&core, buf, n, nowMs());
      taskEXIT_CRITICAL();
      if (rc == 0) {
        keepCommanderAlive();
      }
    }
  }
}

void controllerOutOfTreeInit(void)
{
}

bool controllerOutOfTreeTest(void)
{
  return true;
}

void controllerOutOfTree(control_t *control, const setpoint_t *setpoint, const sensorData_t *sensors,
                         const state_t *state, const stabilizerStep_t stabilizerStep)
{
  (void)setpoint; /* the PWMs come from the app channel, not from the commander */
  (void)sensors;
  (void)state;
  (void)stabilizerStep;
  uint16_t pwm[4];
  taskENTER_CRITICAL();
  mbrl_core_output(&core, nowMs(), pwm);
  logSeq = core.seq;
  taskEXIT_CRITICAL();
  logPwmHi = mbrl_pack_pwm_hi(pwm);
  control->controlMode = controlModeForce;
  for (int i = 0; i < 4; i++) {
    control->normalizedForces[i] = pwm[i] / 65535.0f;
  }
}

LOG_GROUP_START(mbrl)
LOG_ADD(LOG_UINT16, seq, &logSeq)
LOG_ADD(LOG_UINT32, pwm, &logPwmHi)
LOG_GROUP_STOP(mbrl)

PARAM_GROUP_START(mbrl)
PARAM_ADD(PARAM_UINT16, wdMs, &core.wd_ms)
PARAM_ADD(PARAM_UINT8 | PARAM_RONLY, stopped, &core.latched)
PARAM_GROUP_STOP(mbrl)
