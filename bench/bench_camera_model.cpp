// Camera models: skyshade's batched project/unproject (explicit validity, one mrcal call per
// batch) against the naive use (one mrcal call per point, no validity), on the real figueroa
// fisheye (splined and OPENCV8) and the synthetic 200 deg lens. Truth: known rays; error is
// the round trip ray -> pixel -> ray (angle) and pixel -> ray -> pixel (px).
#include <Eigen/Geometry>
#include <cmath>
#include <cstdio>
#include <random>

extern "C" {
#include <mrcal/mrcal.h>
}

#include "bench_common.hpp"
#include "skyshade/calib/camera_model.hpp"

using namespace skyshade;

int main(int argc, char** argv) {
  const bool json = bench::has_flag(argc, argv, "--json");
  const std::string dir = argc > 1 && argv[argc - 1][0] != '-' ? argv[argc - 1] : "fixtures/camera-models";
  if (!json) {
    std::printf("camera models: 20000 rays within the lens's valid region\n");
    std::printf("%-34s %9s %9s %8s %10s %10s %8s %12s %12s\n", "model", "proj ns", "naive ns", "ratio",
                "unproj us", "naive us", "ratio", "ray err rad", "pix err px");
  }
  for (const char* name : {"figueroa-opencv8.cameramodel", "figueroa-splined.cameramodel",
                           "fisheye200-splined.cameramodel"}) {
    const calib::CameraModel model = calib::CameraModel::load(dir + "/" + name);
    mrcal_lensmodel_t lensmodel;
    mrcal_lensmodel_from_name(&lensmodel, model.lensmodel_name().c_str());
    // Rays: unproject a random pixel set, keep the valid ones; these rays are the truth.
    std::mt19937_64 rng(1);
    std::uniform_real_distribution<double> uu(0, model.width_px() - 1), vv(0, model.height_px() - 1);
    std::vector<double> q_seed;
    for (int i = 0; i < 30000; ++i) q_seed.push_back(uu(rng)), q_seed.push_back(vv(rng));
    std::vector<double> rays_all(q_seed.size() / 2 * 3);
    std::vector<calib::PointStatus> st(q_seed.size() / 2);
    model.unproject(q_seed.data(), st.size(), rays_all.data(), st.data());
    std::vector<double> rays, q_truth;
    for (std::size_t i = 0; i < st.size() && rays.size() < 3 * 20000; ++i) {
      if (st[i] != calib::PointStatus::kOk) continue;
      rays.insert(rays.end(), &rays_all[3 * i], &rays_all[3 * i + 3]);
      q_truth.insert(q_truth.end(), &q_seed[2 * i], &q_seed[2 * i + 2]);
    }
    const std::size_t n = rays.size() / 3;
    std::vector<double> q(2 * n), v(3 * n);
    std::vector<calib::PointStatus> status(n);
    const double proj_s = bench::best_time_s([&] { model.project(rays.data(), n, q.data(), status.data()); });
    const double naive_proj_s = bench::best_time_s([&] {
      for (std::size_t i = 0; i < n; ++i)
        mrcal_project(reinterpret_cast<mrcal_point2_t*>(&q[2 * i]), nullptr, nullptr,
                      reinterpret_cast<const mrcal_point3_t*>(&rays[3 * i]), 1, &lensmodel, model.intrinsics().data());
    });
    model.project(rays.data(), n, q.data(), status.data());
    double pix_err = 0;
    for (std::size_t i = 0; i < n; ++i) pix_err = std::max(pix_err, std::hypot(q[2 * i] - q_truth[2 * i], q[2 * i + 1] - q_truth[2 * i + 1]));
    const std::size_t nu = std::min<std::size_t>(n, 4000);
    const double unproj_s = bench::best_time_s([&] { model.unproject(q.data(), nu, v.data(), status.data()); }, 3);
    const double naive_unproj_s = bench::best_time_s([&] {
      for (std::size_t i = 0; i < nu; ++i)
        mrcal_unproject(reinterpret_cast<mrcal_point3_t*>(&v[3 * i]), reinterpret_cast<const mrcal_point2_t*>(&q[2 * i]),
                        1, &lensmodel, model.intrinsics().data());
    }, 3);
    model.unproject(q.data(), nu, v.data(), status.data());
    double ray_err = 0;
    for (std::size_t i = 0; i < nu; ++i) {
      const Eigen::Map<const Eigen::Vector3d> a(&v[3 * i]), b(&rays[3 * i]);
      ray_err = std::max(ray_err, std::atan2(a.cross(b).norm(), a.dot(b)));
    }
    const double pns = proj_s / static_cast<double>(n) * 1e9, npns = naive_proj_s / static_cast<double>(n) * 1e9;
    const double uus = unproj_s / static_cast<double>(nu) * 1e6, nuus = naive_unproj_s / static_cast<double>(nu) * 1e6;
    if (json) {
      std::printf("{\"model\":\"%s\",\"n\":%zu,\"project_ns\":%.1f,\"naive_project_ns\":%.1f,\"unproject_us\":%.2f,"
                  "\"naive_unproject_us\":%.2f,\"max_ray_error_rad\":%.2e,\"max_pixel_error_px\":%.2e}\n",
                  name, n, pns, npns, uus, nuus, ray_err, pix_err);
    } else {
      std::printf("%-34s %9.0f %9.0f %8.2f %10.2f %10.2f %8.2f %12.2e %12.2e\n", name, pns, npns, pns / npns, uus,
                  nuus, uus / nuus, ray_err, pix_err);
    }
  }
  return 0;
}
