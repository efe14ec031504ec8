"""The contract of the IDRRL graph, rclpy-free: topics, message types, QoS and frames
(:mod:`~idrrl_interfaces.arm`), the QoS conversions (:mod:`~idrrl_interfaces.qos`,
:mod:`~idrrl_interfaces.playback`), reading and writing CDR (:mod:`~idrrl_interfaces.cdr`,
:mod:`~idrrl_interfaces.cdr_layout`) and the errors of recorded data
(:mod:`~idrrl_interfaces.errors`)."""
