# rtarm_msgs/Telemetry: one control tick of rtarm-daemon, field for field the wire message
# rtarm_protocol::Telemetry (docs/protocol.md has units and meanings). Generated from that
# struct (cargo run -p rtarm-scenario --example ros2_schema -- telemetry); the test
# scenario/tests/mcap.rs fails while this file differs. Used by the MCAP recordings
# (docs/recording.md); copy the package into a ROS 2 workspace to build it for ros2 bag.
rtarm_msgs/Header header
uint64 state_seq
float64 t_s
float64 state_t_s
float64[3] theta
float64[3] theta_dot
float64[2] x
float64[2] x_dot
float64[3] tau
float64[2] x_d
float64[2] e
float64 beta
float64 y_a
float64[3] z
float64[2] y
float64[3] p
float64[9] phi_hat
int64 wake_latency_ns
uint64 compute_ns
uint64 round_trip_ns
uint64 deadline_misses
uint32 projection_newton_steps
uint32 flags
uint32 fault
uint32 fault_detail
uint64 skipped_periods
uint32 rt_flags
uint32 rt_priority
uint32 heap_allocations
uint32 state_status
uint32 fault_count
uint32 resyncs
uint32 shaping_flags
uint32 param_revision
float64[6] gains
