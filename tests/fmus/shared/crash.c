/*
 * Test doubles of FMUs whose own code crashes: model_fault_hook (called by the
 * generic wrapper on entry of instantiate, get FMU state and get derivatives)
 * crashes the process on call number CRASH_AFTER of CRASH_WHERE, with a null
 * pointer write (SIGSEGV) or, when CRASH_ABORT is 1, abort() (SIGABRT); when
 * CRASH_HANG is 1 it never returns from that call instead (an endless loop).
 * Each crash_* / hang_* plant's model.c sets these macros and includes this file;
 * the dynamics are the damped oscillator of oscillator.c. Compiled on its own
 * (it is listed in sources so that it is copied next to model.c) it is empty.
 */
#ifdef CRASH_WHERE
#include <stdlib.h>
#include <string.h>

#include "model.h"

void model_fault_hook(const char *where) {
    static int calls = 0;
    if (strcmp(where, CRASH_WHERE) != 0) return;
    if (++calls < CRASH_AFTER) return;
#if defined(CRASH_HANG) && CRASH_HANG
    for (volatile unsigned long spin = 0;; spin++) {
    }
#elif CRASH_ABORT
    abort();
#else
    *(volatile int *)0 = 1;
#endif
}
#else
typedef int crash_c_is_included_by_model_c;
#endif
