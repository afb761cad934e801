"""LUDO interface contract: topic table, QoS, frames, versioned JSON records and codecs between
domain data and common_interfaces messages."""
