# The gain set in use (published when one takes effect; transient-local, so a late
# subscriber gets the current one). header.stamp: the sample time it was seen at.
std_msgs/Header header
# Monotonic id of this gain set (0 = none yet).
uint64 gain_id
# Tick at which it took effect.
uint64 applied_tick
# Where it came from: config, cli, tune, revert, trial_revert, reload, autotune_trial, autotune.
string source
# The controller plugin's name.
string controller
# K (4 entries for the Balboa), then the controller's extra parameters.
float64[] values
