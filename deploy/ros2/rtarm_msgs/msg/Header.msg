# rtarm_msgs/Header: the header of every rtarm wire message (rtarm_protocol::Header):
# the sender's protocol version and instance id, the message sequence number and the
# sender's CLOCK_MONOTONIC at publication (ns).
uint32 protocol_version
uint32 instance_id
uint64 seq
uint64 stamp_ns
