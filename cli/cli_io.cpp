#include "cli_io.hpp"

#include <vector>

#include "args.hpp"
#include "skyshade/error.hpp"

namespace skyshade::cli {

Eigen::Matrix3d parse_rotation(const std::string& text, const std::string& option) {
  const std::vector<double> v = parse_number_list(text, option);
  if (v.size() != 9) throw UsageError(option + ": expected 9 numbers (row-major), got " + std::to_string(v.size()));
  Eigen::Matrix3d R;
  for (int k = 0; k < 9; ++k) R(k / 3, k % 3) = v[static_cast<std::size_t>(k)];
  return R;
}

void refuse_out_inside_input(const std::filesystem::path& out, const std::filesystem::path& input,
                             const std::string& option) {
  namespace fs = std::filesystem;
  std::error_code ec_out, ec_in;
  const fs::path o = fs::weakly_canonical(fs::absolute(out), ec_out);
  const fs::path i = fs::weakly_canonical(fs::absolute(input), ec_in);
  if (ec_out || ec_in) return;  // unresolvable: the command's own open/create reports it
  // Component-wise prefix: /data/rec2 is not inside /data/rec.
  auto ie = i.begin(), oe = o.begin();
  for (; ie != i.end() && !ie->empty(); ++ie, ++oe)
    if (oe == o.end() || *oe != *ie) return;
  throw UsageError(option + " '" + out.string() + "' is " + (o == i ? "" : "inside ") + "the input '" +
                   input.string() + "': choose a directory outside it");
}

}  // namespace skyshade::cli
