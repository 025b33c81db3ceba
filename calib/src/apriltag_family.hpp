#pragma once
// The one RAII owner of a libapriltag tag family (tag36h11, tag25h9, tag16h5), for the detector
// (detect.cpp) and the board patterns (board.cpp). Header-only: the library's family
// constructors are all it wraps.
#include <apriltag.h>
#include <tag16h5.h>
#include <tag25h9.h>
#include <tag36h11.h>

#include <string>
#include <utility>

#include "skyshade/error.hpp"

namespace skyshade::calib::detail {

// Rewrites a family created by libapriltag for tags whose black border is border_bits wide
// (Kalibr prints 2): the same codes, the data bits moved inwards, width_at_border and
// total_width grown. kalibr_family.cpp. Throws InvalidArgument for border_bits outside 1..2.
void widen_family_border(apriltag_family_t* family, int border_bits);

class AprilTagFamily {
 public:
  // InvalidArgument for a family libapriltag's build here does not have. border_bits 2: the
  // family's variant with Kalibr's 2-bit black border.
  explicit AprilTagFamily(const std::string& name, int border_bits = 1) {
    if (name == "tag36h11") {
      family_ = tag36h11_create();
      destroy_ = tag36h11_destroy;
    } else if (name == "tag25h9") {
      family_ = tag25h9_create();
      destroy_ = tag25h9_destroy;
    } else if (name == "tag16h5") {
      family_ = tag16h5_create();
      destroy_ = tag16h5_destroy;
    } else {
      throw InvalidArgument("unknown tag family '" + name + "' (known: tag36h11, tag25h9, tag16h5)");
    }
    if (border_bits != 1) {
      try {
        widen_family_border(family_, border_bits);
      } catch (...) {
        destroy_(family_);
        throw;
      }
    }
  }
  ~AprilTagFamily() {
    if (family_) destroy_(family_);
  }
  AprilTagFamily(const AprilTagFamily&) = delete;
  AprilTagFamily& operator=(const AprilTagFamily&) = delete;
  AprilTagFamily(AprilTagFamily&& other) noexcept
      : family_(std::exchange(other.family_, nullptr)), destroy_(other.destroy_) {}
  AprilTagFamily& operator=(AprilTagFamily&& other) noexcept {
    if (this != &other) {
      if (family_) destroy_(family_);
      family_ = std::exchange(other.family_, nullptr);
      destroy_ = other.destroy_;
    }
    return *this;
  }

  apriltag_family_t* get() const { return family_; }
  apriltag_family_t* operator->() const { return family_; }

 private:
  apriltag_family_t* family_ = nullptr;
  void (*destroy_)(apriltag_family_t*) = nullptr;
};

}  // namespace skyshade::calib::detail
