"""ODrive CANSimple (firmware 0.6.x) over python-can: the DBC, its codec and a two-axis torque driver."""
