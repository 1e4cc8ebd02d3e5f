/* The FreeRTOS names the mbrl app uses, as crazyflie-firmware 2026.08 configures them
 * (src/config/FreeRTOSConfig.h: 1 kHz tick, 32-bit ticks, T2M(X) = X; vendor/FreeRTOS
 * portable/GCC/ARM_CM4F/portmacro.h: TickType_t). CI compile only. */
#ifndef MBRL_CI_FREERTOS_H
#define MBRL_CI_FREERTOS_H

#include <stdint.h>

typedef uint32_t TickType_t;

#define T2M(X) ((unsigned int)(X))
#define M2T(X) ((unsigned int)(X))

void vPortEnterCritical(void);
void vPortExitCritical(void);

#endif
