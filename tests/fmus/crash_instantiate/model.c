/* The oscillator FMU that segfaults in instantiate (see ../shared/crash.c). */
#define CRASH_WHERE "instantiate"
#define CRASH_AFTER 1
#define CRASH_ABORT 0
#include "crash.c"
