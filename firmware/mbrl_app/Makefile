# Out-of-tree build of the mbrl app against crazyflie-firmware (Kbuild, tools/make/oot.mk).
#   make CRAZYFLIE_BASE=/path/to/crazyflie-firmware      -> build/cf2.bin
#   make CRAZYFLIE_BASE=... cload                        -> flash over the Crazyradio
CRAZYFLIE_BASE ?= $(HOME)/crazyflie-firmware
OOT_CONFIG := $(PWD)/app-config
EXTRA_CFLAGS += -I$(PWD)/src

include $(CRAZYFLIE_BASE)/tools/make/oot.mk
