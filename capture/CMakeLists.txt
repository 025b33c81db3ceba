# capture: camera sources, brackets, recording and replay. The only module that will link
# Aravis and V4L2 (issue: Capture); for now it holds the clocks frames carry.
skyshade_module(capture
  SOURCES src/clock.cpp
  PUBLIC_DEPS skyshade::calib)
