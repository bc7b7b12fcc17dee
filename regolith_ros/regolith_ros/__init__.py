"""The project's rclpy utilities, in one place: `qos` (the profiles of docs/interfaces.md), `stamps`
(builtin_interfaces/Time <-> integer nanoseconds), `parameters` (the rules every node's parameters
are checked by, and declaring them from a typed config) and `node.run_node` (every node's main()).
The cores never import this package; only the nodes do."""
