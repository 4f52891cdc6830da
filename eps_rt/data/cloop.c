/* eps-rt bench: the C reference loop on absolute clock_nanosleep deadlines.
 *
 * usage: cloop PERIOD_NS DURATION_S RT CPU
 *   RT = 1: SCHED_FIFO priority 49, mlockall, timer slack 1 ns (each refusal noted);
 *   RT = 0: the plain loop (SCHED_OTHER, default 50 us timer slack).
 *   CPU >= 0 pins the thread to that CPU.
 * Lateness = wake-up time - deadline (CLOCK_MONOTONIC). A wake-up after the next deadline
 * skips the missed deadlines and counts them (as eps_rt.timing.Ticker does).
 * Prints one JSON object: cycles, missed, max_ns, refused, and a sparse 1 us histogram.
 */
#define _GNU_SOURCE
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/prctl.h>
#include <time.h>

#define NBINS 20001

static long long ts_ns(const struct timespec *t) {
    return (long long)t->tv_sec * 1000000000LL + t->tv_nsec;
}

static void add_ns(struct timespec *t, long long ns) {
    long long v = ts_ns(t) + ns;
    t->tv_sec = v / 1000000000LL;
    t->tv_nsec = v % 1000000000LL;
}

static long long hist[NBINS];

int main(int argc, char **argv) {
    if (argc != 5) {
        fprintf(stderr, "usage: %s PERIOD_NS DURATION_S RT CPU\n", argv[0]);
        return 2;
    }
    long long period = atoll(argv[1]);
    double duration = atof(argv[2]);
    int rt = atoi(argv[3]);
    int cpu = atoi(argv[4]);
    char refused[256] = "";
    if (cpu >= 0) {
        cpu_set_t set;
        CPU_ZERO(&set);
        CPU_SET(cpu, &set);
        if (sched_setaffinity(0, sizeof set, &set)) strcat(refused, "affinity ");
    }
    if (rt) {
        struct sched_param p;
        memset(&p, 0, sizeof p);
        p.sched_priority = 49;
        if (sched_setscheduler(0, SCHED_FIFO, &p)) strcat(refused, "sched_fifo ");
        if (mlockall(MCL_CURRENT | MCL_FUTURE)) strcat(refused, "mlockall ");
        if (prctl(PR_SET_TIMERSLACK, 1UL, 0, 0, 0)) strcat(refused, "timer_slack ");
    }
    long long n = (long long)(duration * 1e9 / (double)period);
    long long cycles = 0, missed = 0, max_ns = 0;
    struct timespec deadline, now;
    clock_gettime(CLOCK_MONOTONIC, &deadline);
    add_ns(&deadline, 10 * period);
    for (long long k = 0; k < n; ++k) {
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &deadline, NULL);
        clock_gettime(CLOCK_MONOTONIC, &now);
        long long late = ts_ns(&now) - ts_ns(&deadline);
        if (late < 0) late = 0;
        long long bin = late / 1000;
        hist[bin < NBINS - 1 ? bin : NBINS - 1]++;
        if (late > max_ns) max_ns = late;
        ++cycles;
        long long skip = late / period;
        if (skip > n - 1 - k) skip = n - 1 - k;     /* only deadlines of this run count */
        missed += skip;
        k += skip;
        add_ns(&deadline, (skip + 1) * period);
    }
    printf("{\"cycles\": %lld, \"missed\": %lld, \"max_ns\": %lld, \"refused\": \"%s\", "
           "\"hist\": {", cycles, missed, max_ns, refused);
    int first = 1;
    for (int b = 0; b < NBINS; ++b) {
        if (hist[b]) {
            printf("%s\"%d\": %lld", first ? "" : ", ", b, hist[b]);
            first = 0;
        }
    }
    printf("}}\n");
    return 0;
}
