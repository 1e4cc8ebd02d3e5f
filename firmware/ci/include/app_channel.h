/* crazyflie-firmware 2026.08 src/modules/interface/app_channel.h, as the mbrl app uses it. */
#ifndef MBRL_CI_APP_CHANNEL_H
#define MBRL_CI_APP_CHANNEL_H

#include <stddef.h>

#define APPCHANNEL_MTU (30)

void appchannelSendPacket(void *data, size_t length);
size_t appchannelReceivePacket(void *buffer, size_t max_length, int timeout_ms);

#endif
