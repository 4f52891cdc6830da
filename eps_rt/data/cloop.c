/* eps-rt bench: the C reference loop on absolute clock_nanosleep deadlines.
 *
 * usage: cloop PERIOD_NS DURATION_S PRIORITY CPU MLOCKALL SLACK_NS
 *   PRIORITY 1..99: SCHED_FIFO at that priority; 0: SCHED_OTHER.
 *   CPU >= 0 pins the thread to that CPU; -1 leaves the affinity alone.
 *   MLOCKALL 1: mlockall(MCL_CURRENT | MCL_FUTURE); 0: none.
 *   SLACK_NS > 0: prctl(PR_SET_TIMERSLACK) to that [ns]; 0: the default 50 us slack.
 *   (the bench passes the service's effective [rt] settings for the c_rt phase, zeros for
 *   the plain c phase; each setting the OS refuses is named in "refused")
 * Lateness = wake-up time - deadline (CLOCK_MONOTONIC). A wake-up after the next deadline
 * skips the missed deadlines and counts them (as eps_rt.timing.Ticker does).
 * Prints one JSON object: cycles, missed, max_ns, refused, in_effect (the settings as the
 * kernel reports them at the end: policy "fifo" or "other", priority, cpu (-1: not pinned
 * to one), mlocked (VmLck > 0), timer_slack_ns), and a sparse 1 us histogram.
 */
#define _GNU_SOURCE
#include <errno.h>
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

/* VmLck of /proc/self/status [kB] (-1: unreadable) */
static long long locked_kb(void) {
    FILE *f = fopen("/proc/self/status", "r");
    char line[256];
    long long kb = -1;
    if (!f) return -1;
    while (fgets(line, sizeof line, f))
        if (sscanf(line, "VmLck: %lld", &kb) == 1) break;
    fclose(f);
    return kb;
}

/* argv[i] as an integer within lo..hi, else the usage line and exit 2 */
static long long arg(char **argv, int i, long long lo, long long hi, const char *name) {
    char *end;
    errno = 0;
    long long v = strtoll(argv[i], &end, 10);
    if (errno || end == argv[i] || *end || v < lo || v > hi) {
        fprintf(stderr, "cloop: %s %s: must be an integer within %lld..%lld\n", name,
                argv[i], lo, hi);
        exit(2);
    }
    return v;
}

int main(int argc, char **argv) {
    if (argc != 7) {
        fprintf(stderr, "usage: %s PERIOD_NS DURATION_S PRIORITY CPU MLOCKALL SLACK_NS\n",
                argv[0]);
        return 2;
    }
    long long period = arg(argv, 1, 1000, 1000000000LL, "PERIOD_NS");
    double duration = atof(argv[2]);
    int priority = (int)arg(argv, 3, 0, 99, "PRIORITY");
    int cpu = (int)arg(argv, 4, -1, CPU_SETSIZE - 1, "CPU");
    int lock = (int)arg(argv, 5, 0, 1, "MLOCKALL");
    unsigned long slack = (unsigned long)arg(argv, 6, 0, 1000000000LL, "SLACK_NS");
    char refused[256] = "";
    if (cpu >= 0) {
        cpu_set_t set;
        CPU_ZERO(&set);
        CPU_SET(cpu, &set);
        if (sched_setaffinity(0, sizeof set, &set)) strcat(refused, "affinity ");
    }
    if (priority > 0) {
        struct sched_param p;
        memset(&p, 0, sizeof p);
        p.sched_priority = priority;
        if (sched_setscheduler(0, SCHED_FIFO, &p)) strcat(refused, "sched_fifo ");
    }
    if (lock && mlockall(MCL_CURRENT | MCL_FUTURE)) strcat(refused, "mlockall ");
    if (slack && prctl(PR_SET_TIMERSLACK, slack, 0, 0, 0)) strcat(refused, "timer_slack ");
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
    struct sched_param param;
    int policy = sched_getscheduler(0);
    if (sched_getparam(0, &param)) param.sched_priority = -1;
    cpu_set_t mask;
    int pinned = -1;
    if (sched_getaffinity(0, sizeof mask, &mask) == 0 && CPU_COUNT(&mask) == 1)
        for (int c = 0; c < CPU_SETSIZE; ++c)
            if (CPU_ISSET(c, &mask)) pinned = c;
    printf("{\"cycles\": %lld, \"missed\": %lld, \"max_ns\": %lld, \"refused\": \"%s\", "
           "\"in_effect\": {\"policy\": \"%s\", \"priority\": %d, \"cpu\": %d, "
           "\"mlocked\": %d, \"timer_slack_ns\": %d}, \"hist\": {", cycles, missed, max_ns,
           refused, policy == SCHED_FIFO ? "fifo" : "other", param.sched_priority, pinned,
           locked_kb() > 0, prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0));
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
