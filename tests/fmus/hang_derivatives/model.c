/* The oscillator FMU that never returns from get derivatives call 100 (see ../shared/crash.c). */
#define CRASH_WHERE "get_derivatives"
#define CRASH_AFTER 100
#define CRASH_ABORT 0
#define CRASH_HANG 1
#include "crash.c"
