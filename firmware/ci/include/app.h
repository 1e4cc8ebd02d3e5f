/* crazyflie-firmware 2026.08 src/modules/interface/app.h, as the mbrl app uses it (CI compile). */
#ifndef MBRL_CI_APP_H
#define MBRL_CI_APP_H

void appMain(void);

#endif
