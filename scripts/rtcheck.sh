#!/usr/bin/env bash
# Is this computer fit to run the control loop? Measures how late the
# processor the control thread keeps (the last one) wakes a real-time thread
# at the loop's period, with the field's standard tool, cyclictest (Debian's
# rt-tests), installed if missing. A wake-up later than the loop's spare time
# in a period is a processor held away from the loop: where it lands in the
# loop's work, that iteration overruns.
#
#   scripts/rtcheck.sh [SECONDS] [RATE_HZ]      (make rtcheck)
set -euo pipefail
SECS=${1:-60}
RATE=${2:-1000}
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
if ! command -v cyclictest >/dev/null 2>&1; then
  echo "rtcheck: installing rt-tests (cyclictest)"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends rt-tests
fi
CPU=$(( $(nproc) - 1 ))
PERIOD_US=$(( 1000000 / RATE ))
HIST=$(mktemp)
trap 'rm -f "$HIST"' EXIT
echo "rtcheck: ${SECS} s of wake-ups every ${PERIOD_US} us on processor ${CPU}, priority 50 (FIFO), as the control thread runs"
$SUDO cyclictest --mlockall --priority=50 --affinity="$CPU" --threads=1 --interval="$PERIOD_US" \
  --duration="$SECS" --quiet --histogram=100000 > "$HIST"
virt="no"
grep -qw hypervisor /proc/cpuinfo && virt="yes"
awk -v period="$PERIOD_US" -v virt="$virt" '
  /^# Max Latencies:/ { max = $4 + 0 }
  /^# Avg Latencies:/ { avg = $4 + 0 }
  /^# Total:/         { total = $3 + 0 }
  !/^#/ && NF >= 2    { if ($1 + 0 >= period / 2) half += $2; if ($1 + 0 >= period) full += $2 }
  END {
    printf "{\"virtual_machine\": %s, \"period_us\": %d, \"wakeups\": %d, \"latency_avg_us\": %d, \"latency_max_us\": %d, \"late_over_half_period\": %d, \"late_over_a_period\": %d}\n", (virt == "yes" ? "true" : "false"), period, total, avg, max, half + 0, full + 0
    if (max < period / 2) {
      print "rtcheck: fit: the processor was never held from the loop for half a period"
    } else {
      printf "rtcheck: NOT fit for a loop without overruns: the processor was held from a real-time thread for up to %.1f ms, %d times over half a period (%d over a whole one)%s\n", max / 1000, half, full, (virt == "yes" ? "; this is a virtual machine, whose host takes its processors away: use dedicated cores or real hardware" : "")
    }
  }' "$HIST"
