/* The oscillator FMU that segfaults in get FMU state (see ../shared/crash.c). */
#define CRASH_WHERE "get_fmu_state"
#define CRASH_AFTER 1
#define CRASH_ABORT 0
#include "crash.c"
