/* The oscillator FMU that calls abort() in get derivatives on call 200 (see ../shared/crash.c). */
#define CRASH_WHERE "get_derivatives"
#define CRASH_AFTER 200
#define CRASH_ABORT 1
#include "crash.c"
