# The loop's timing statistics, once a second.
std_msgs/Header header
# Last tick counted.
uint64 tick
# CLOCK_MONOTONIC when published [ns].
uint64 time_ns
# Loop period [ns].
uint64 period_ns
# The window since the previous Stats.
LoopWindow window
# Everything since the loop started.
LoopWindow total
