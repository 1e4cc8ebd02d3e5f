/* The FreeRTOS task API the mbrl app uses (vendor/FreeRTOS/include/task.h of the release). */
#ifndef MBRL_CI_TASK_H
#define MBRL_CI_TASK_H

#include "FreeRTOS.h"

TickType_t xTaskGetTickCount(void);

#define taskENTER_CRITICAL() vPortEnterCritical()
#define taskEXIT_CRITICAL() vPortExitCritical()

#endif
