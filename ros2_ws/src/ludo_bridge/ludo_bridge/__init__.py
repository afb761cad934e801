"""Graph edge: MAVLink bridge node, SITL-style vehicle emulator, mission export, MCAP recorder
node, bag replay evaluation."""
