/* DEBUG_PRINT as the mbrl app uses it (src/utils/interface/debug.h of the release prints
 * through the console's printf-like function). Declared with printf's format checking. */
#ifndef MBRL_CI_DEBUG_H
#define MBRL_CI_DEBUG_H

int consolePrintf(const char *fmt, ...) __attribute__((format(printf, 1, 2)));

#define DEBUG_PRINT(fmt, ...) consolePrintf(DEBUG_MODULE ": " fmt, ##__VA_ARGS__)

#endif
