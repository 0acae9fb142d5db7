/*
 * How far apart the two cores a process's threads run on are: the round trip of a cache
 * line between the calling thread and a second one (each waits for the other's store, then
 * stores). On one chip's shared cache it is a little over 100 ns; between two of a
 * processor's core complexes, or where a virtual machine's host has put the two vCPUs far
 * apart, three or more times that. A threaded filter step hands data between its threads
 * many times per step, so bench_threads.py prints it beside its timings.
 */
#include <pthread.h>
#include <stdatomic.h>
#include <time.h>

static _Alignas(64) atomic_long turn;

static double seconds(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static void *answer(void *arg) {
    long v;
    (void)arg;
    for (;;) {
        while ((v = atomic_load(&turn)) % 2 == 0)
            if (v < 0) return NULL;
        atomic_store(&turn, v + 1);
    }
}

/* The mean round trip in nanoseconds over about `duration` seconds (-1: no thread). */
double round_trip_ns(double duration) {
    pthread_t other;
    long trips = 0;
    double t0;
    atomic_store(&turn, 0);
    if (pthread_create(&other, NULL, answer, NULL)) return -1.0;
    t0 = seconds();
    while (seconds() - t0 < duration) {
        long k;
        for (k = 0; k < 1000; k++) {
            const long v = atomic_load(&turn);
            atomic_store(&turn, v + 1);
            while (atomic_load(&turn) == v + 1) {}
        }
        trips += 1000;
    }
    t0 = seconds() - t0;
    atomic_store(&turn, -2);
    pthread_join(other, NULL);
    return 1e9 * t0 / (double)trips;
}
