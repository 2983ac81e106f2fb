/*
 * The loop of bench/tick_floor.py in C: sleep to absolute deadlines on CLOCK_MONOTONIC at a
 * rate, serve one tick per wake-up, lose the ticks slept through. Prints one JSON object.
 *
 * Build and run: cc -O2 -o tick_floor bench/tick_floor.c && ./tick_floor [rate_hz] [seconds]
 */
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#define STALL_PERIODS 2

static long long now_ns(void)
{
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return t.tv_sec * 1000000000LL + t.tv_nsec;
}

int main(int argc, char ** argv)
{
  double rate_hz = argc > 1 ? atof(argv[1]) : 1000.0;
  double seconds = argc > 2 ? atof(argv[2]) : 10.0;
  if (!(rate_hz > 0.0) || !(seconds > 0.0)) {
    fprintf(stderr, "usage: tick_floor [rate_hz > 0] [seconds > 0]\n");
    return 2;
  }
  long long period = (long long)(1e9 / rate_hz);
  long long start = now_ns();
  long long end = start + (long long)(seconds * 1e9);
  long long deadline = start + period;
  long long previous = start;
  long long stalled = 0;
  long served = 0, missed = 0, stalls = 0;
  while (deadline < end) {
    struct timespec until = {deadline / 1000000000LL, deadline % 1000000000LL};
    clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &until, NULL);
    long long now = now_ns();
    long due = 1 + (long)((now - deadline) / period);
    served += 1;
    missed += due - 1;
    if (now - previous > STALL_PERIODS * period) {
      stalls += 1;
      stalled += now - previous - period;
    }
    previous = now;
    deadline += due * period;
  }
  printf("{\"rate_hz\": %g, \"seconds\": %g, \"served\": %ld, \"periods\": %ld, "
    "\"served_fraction\": %.6f, \"stalls\": %ld, \"stalled_fraction\": %.6f}\n",
    rate_hz, seconds, served, served + missed, (double)served / (served + missed), stalls,
    stalled * 1e-9 / seconds);
  return 0;
}
