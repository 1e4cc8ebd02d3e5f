/* The log-table macros the mbrl app uses, with crazyflie-firmware 2026.08's type codes
 * (src/modules/interface/log.h): each group becomes a static table of (type, name, address)
 * entries in a .log.<group> section, as the release's do. CI compile only. */
#ifndef MBRL_CI_LOG_H
#define MBRL_CI_LOG_H

#include <stdint.h>

struct log_s {
  uint8_t type;
  const char *name;
  void *address;
};

#define LOG_UINT8 1
#define LOG_UINT16 2
#define LOG_UINT32 3
#define LOG_INT8 4
#define LOG_INT16 5
#define LOG_INT32 6
#define LOG_FLOAT 7
#define LOG_FP16 8

#define LOG_GROUP 0x80
#define LOG_START 1
#define LOG_STOP 0

#define LOG_ADD(TYPE, NAME, ADDRESS) {.type = (TYPE), .name = #NAME, .address = (void *)(ADDRESS)},
#define LOG_GROUP_START(NAME)                                                                   \
  static const struct log_s mbrl_ci_logs_##NAME[] __attribute__((section(".log." #NAME), used)) = { \
      {.type = LOG_GROUP | LOG_START, .name = #NAME, .address = 0},
#define LOG_GROUP_STOP(NAME)                                                \
  {.type = LOG_GROUP | LOG_STOP, .name = "stop_" #NAME, .address = 0}, \
  };

#endif
