/* crazyflie-firmware 2026.08 src/modules/interface/controller/controller.h: the out-of-tree
 * controller hooks the mbrl app defines (CONFIG_CONTROLLER_OOT). */
#ifndef MBRL_CI_CONTROLLER_H
#define MBRL_CI_CONTROLLER_H

#include <stdbool.h>

#include "stabilizer_types.h"

void controllerOutOfTreeInit(void);
bool controllerOutOfTreeTest(void);
void controllerOutOfTree(control_t *control, const setpoint_t *setpoint,
                         const sensorData_t *sensors, const state_t *state,
                         const stabilizerStep_t stabilizerStep);

#endif
