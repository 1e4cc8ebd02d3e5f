/* crazyflie-firmware 2026.08 src/modules/interface/commander.h, as the mbrl app uses it. */
#ifndef MBRL_CI_COMMANDER_H
#define MBRL_CI_COMMANDER_H

#include "stabilizer_types.h"

#define COMMANDER_PRIORITY_DISABLE 0
#define COMMANDER_PRIORITY_LOWEST 1
#define COMMANDER_PRIORITY_HIGHLEVEL 1
#define COMMANDER_PRIORITY_CRTP 2
#define COMMANDER_PRIORITY_EXTRX 3

void commanderSetSetpoint(setpoint_t *setpoint, int priority);

#endif
