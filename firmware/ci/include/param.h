/* The parameter-table macros the mbrl app uses, with crazyflie-firmware 2026.08's type bits
 * (src/modules/interface/param.h). CI compile only. */
#ifndef MBRL_CI_PARAM_H
#define MBRL_CI_PARAM_H

#include <stdint.h>

struct param_s {
  uint8_t type;
  uint8_t extended_type;
  const char *name;
  void *address;
};

#define PARAM_1BYTE 0x00
#define PARAM_2BYTES 0x01
#define PARAM_4BYTES 0x02
#define PARAM_8BYTES 0x03
#define PARAM_TYPE_INT (0x00 << 2)
#define PARAM_TYPE_FLOAT (0x01 << 2)
#define PARAM_SIGNED (0x00 << 3)
#define PARAM_UNSIGNED (0x01 << 3)
#define PARAM_GROUP (0x01 << 7)
#define PARAM_RONLY (1 << 6)
#define PARAM_START 1
#define PARAM_STOP 0

#define PARAM_UINT8 (PARAM_1BYTE | PARAM_TYPE_INT | PARAM_UNSIGNED)
#define PARAM_UINT16 (PARAM_2BYTES | PARAM_TYPE_INT | PARAM_UNSIGNED)
#define PARAM_UINT32 (PARAM_4BYTES | PARAM_TYPE_INT | PARAM_UNSIGNED)
#define PARAM_INT8 (PARAM_1BYTE | PARAM_TYPE_INT | PARAM_SIGNED)
#define PARAM_INT16 (PARAM_2BYTES | PARAM_TYPE_INT | PARAM_SIGNED)
#define PARAM_INT32 (PARAM_4BYTES | PARAM_TYPE_INT | PARAM_SIGNED)
#define PARAM_FLOAT (PARAM_4BYTES | PARAM_TYPE_FLOAT)

#define PARAM_ADD(TYPE, NAME, ADDRESS) \
  {.type = (TYPE), .extended_type = 0, .name = #NAME, .address = (void *)(ADDRESS)},
#define PARAM_GROUP_START(NAME)                                                                   \
  static struct param_s mbrl_ci_params_##NAME[] __attribute__((section(".param." #NAME), used)) = { \
      {.type = PARAM_GROUP | PARAM_START, .extended_type = 0, .name = #NAME, .address = 0},
#define PARAM_GROUP_STOP(NAME)                                                             \
  {.type = PARAM_GROUP | PARAM_STOP, .extended_type = 0, .name = "stop_" #NAME, .address = 0}, \
  };

#endif
