/* Declarations the mbrl app uses from crazyflie-firmware 2026.08 src/modules/interface/
 * stabilizer_types.h, written for the CI compile (firmware/ci/compile.sh): the types the app
 * touches, with the release's names, member types and enumerator values. Not the firmware's
 * header: members the app does not use are left out or opaque. */
#ifndef MBRL_CI_STABILIZER_TYPES_H
#define MBRL_CI_STABILIZER_TYPES_H

#include <stdbool.h>
#include <stdint.h>

typedef uint32_t stabilizerStep_t;

#define STABILIZER_NR_OF_MOTORS 4

typedef struct sensorData_s sensorData_t; /* opaque here: passed through by pointer */
typedef struct state_s state_t;           /* opaque here */

typedef enum control_mode_e {
  controlModeLegacy = 0,
  controlModeForceTorque = 1,
  controlModeForce = 2,
} control_mode_t;

typedef struct control_s {
  union {
    struct {
      int16_t roll;
      int16_t pitch;
      int16_t yaw;
      float thrust;
    };
    struct {
      float thrustSi;
      float torque[3];
    };
    float normalizedForces[STABILIZER_NR_OF_MOTORS]; /* controlModeForce: 0.0 ... 1.0 */
  };
  control_mode_t controlMode;
} control_t;

typedef enum mode_e {
  modeDisable = 0,
  modeAbs,
  modeVelocity
} stab_mode_t;

typedef struct {
  stab_mode_t x;
  stab_mode_t y;
  stab_mode_t z;
  stab_mode_t roll;
  stab_mode_t pitch;
  stab_mode_t yaw;
  stab_mode_t quat;
} setpoint_mode_t;

/* the release's setpoint_t: timestamp first, mode last; the members between (attitude, rates,
 * quaternion, thrust, position, velocity, acceleration, jerk, velocity_body) are not used by the
 * app and are left out, so this layout is NOT the release's: the CI compile checks the names
 * and types the app uses, firmware/build.sh against the real tree checks everything. */
typedef struct setpoint_s {
  uint32_t timestamp;
  setpoint_mode_t mode;
} setpoint_t;

#endif
