// The session plots' binning (cli/svg.hpp): a session of any length is drawn in a bounded number
// of elements, and every sample lands in exactly one bin.
#include <gtest/gtest.h>

#include <cstddef>

#include "svg.hpp"

namespace skyshade::cli {
namespace {

void expect_partition(std::size_t n, std::size_t max_bins) {
  const auto bins = plot_bins(n, max_bins);
  ASSERT_EQ(bins.size(), std::min(n, std::max<std::size_t>(max_bins, 1))) << n << " samples, " << max_bins << " bins";
  std::size_t next = 0, smallest = n, largest = 0;
  for (const auto& [begin, end] : bins) {
    EXPECT_EQ(begin, next) << "bins must be consecutive";
    ASSERT_GT(end, begin) << "no bin may be empty";
    smallest = std::min(smallest, end - begin);
    largest = std::max(largest, end - begin);
    next = end;
  }
  EXPECT_EQ(next, n) << "every sample in a bin";
  if (!bins.empty()) {
    EXPECT_LE(largest - smallest, 1u) << "near-equal bins";
  }
}

TEST(PlotBins, FewSamplesAreOneBinEach) {
  const auto bins = plot_bins(5, kPlotMaxBins);
  ASSERT_EQ(bins.size(), 5u);
  for (std::size_t k = 0; k < 5; ++k) EXPECT_EQ(bins[k], std::make_pair(k, k + 1));
}

TEST(PlotBins, NoSamplesNoBins) {
  EXPECT_TRUE(plot_bins(0, kPlotMaxBins).empty());
  EXPECT_TRUE(plot_bins(0, 0).empty());
}

TEST(PlotBins, ALongSessionIsBoundedAndPartitioned) {
  // An 8-hour live session at 30 HMD frames a second.
  for (const std::size_t n : {std::size_t{641}, std::size_t{1000}, std::size_t{864000}, std::size_t{1} << 33})
    expect_partition(n, kPlotMaxBins);
  for (const std::size_t n : {std::size_t{1}, std::size_t{2}, std::size_t{7}, std::size_t{640}}) expect_partition(n, kPlotMaxBins);
}

TEST(PlotBins, ZeroBinsAskedMeansOne) {
  const auto bins = plot_bins(10, 0);
  ASSERT_EQ(bins.size(), 1u);
  EXPECT_EQ(bins[0], std::make_pair(std::size_t{0}, std::size_t{10}));
}

}  // namespace
}  // namespace skyshade::cli
