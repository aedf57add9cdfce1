# One tick of the poise control loop: every field of the daemon's StateSample.
# header.stamp is the tick's start (CLOCK_MONOTONIC, the daemon's time_ns); frame base_link.
std_msgs/Header header
# Tick number since the loop started.
uint64 tick
# CLOCK_MONOTONIC at the tick's start [ns] (virtual in lockstep simulation).
uint64 time_ns
# Estimated state [phi, theta, phi_dot, theta_dot] [rad, rad, rad/s, rad/s].
float64[4] x
# Plant truth in simulation, NaN on hardware.
float64[4] x_true
# Reference wheel angle r(t) [rad].
float64 r_rad
# Voltage applied to the motors after the supervisor [V].
float64 u_v
# Controller output before the supervisor [V].
float64 u_raw_v
# Id of the gain set in use.
uint64 gain_id
# Id of the controller instance in use.
uint32 controller_id
# Bits of poise's state flags (armed, tripped, saturated, trial, exciting, ...).
uint32 flags
# Wake time minus deadline [ns] (negative if woken early).
int64 wake_latency_ns
# Time from wake to publish of the previous tick [ns].
uint32 compute_ns
# Excitation added to u [V], 0 otherwise.
float64 excitation_v
# Accumulated encoder counts, left and right, wrapping (161 per wheel radian).
int32[2] enc_counts
# Raw gyro pitch rate, bias and noise included [rad/s].
float64 gyro_radps
# Raw accelerometer [x, z] in the board's frame [LSB, 0.061 mg each].
int16[2] accel_lsb
# Board time at sampling [us], wrapping (0 before the first frame).
uint32 board_time_us
# The controller's output before compensation, excitation and limits [V]; NaN if unreported.
float64 u_fb_v
# The integral state x5 = integral of (phi - r) dt [rad s]; NaN without integral action.
float64 x_int
