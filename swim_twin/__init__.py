"""swim_twin: the physical twin, a stand-in for the real SpiRob rig.

A second MuJoCo plant with its own (frozen, literature-sourced) dynamics and camera look, reached
only as hardware is: an MJPEG camera stream on 127.0.0.1 and ODrive CANSimple frames on a CAN bus.
The experimenter channel (reset, lay out a trial, referee verdict) is for test and trial harnesses
only. Deployment code never imports this package (a test enforces it).
"""
