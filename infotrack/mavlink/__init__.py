"""MAVLink helpers both ends use: message signing and whole-datagram parsing on UDP."""
