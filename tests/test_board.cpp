// Boards: lattice geometry, definition file round trip, Kalibr import, print files.
#include <gtest/gtest.h>
#include "skyshade/calib/board.hpp"
TEST(Board, Placeholder) { SUCCEED(); }
