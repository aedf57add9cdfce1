# The loop's timing over a span of ticks.
# Ticks counted.
uint64 ticks
# Ticks that overran their period.
uint64 overruns
# Wake-up latency percentiles and maximum [ns].
int64 latency_p50_ns
int64 latency_p99_ns
int64 latency_max_ns
# Longest compute time [ns].
uint64 compute_max_ns
# Wake-up latency histogram (poise's 32 logarithmic buckets).
uint64[32] histogram
