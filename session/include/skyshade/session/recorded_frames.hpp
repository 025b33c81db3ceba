#pragma once
// Recorded (or live) camera frames as the session loop's inputs: a sky frame as one exposure of
// a bracket, an HMD frame as RGB. InvalidArgument for what a frame cannot be.
#include <string>

#include "skyshade/capture/frame.hpp"
#include "skyshade/luminance/radiometry.hpp"
#include "skyshade/runtime/compositor.hpp"
#include "skyshade/runtime/recombine.hpp"

namespace skyshade::session {

std::string cfa_of(capture::PixelFormat format);                        // "RGGB", ..., "none"
luminance::BracketFrame bracket_frame_of(const capture::Frame& frame);  // raw mono / Bayer / RGB
// MJPEG decoded, YUYV / RGB8 / Mono8 / Mono16 converted; the size must be width x height.
runtime::RgbImage rgb_of(const capture::Frame& frame, int width, int height);

// A plane's alpha as a float RGB EXR (rows along v). Throws IoError naming the path.
void write_alpha_exr(const std::string& path, const runtime::PlaneImage& image);
// An RGB image as PNG (fast compression). Throws IoError naming the path.
void write_png(const std::string& path, const runtime::RgbImage& image);

}  // namespace skyshade::session
