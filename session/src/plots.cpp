// The session's report plots and tables (SVG charts, the bracket notes): drawn from the loop's
// records after the last frame.
#include "plots.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "skyshade/session/svg.hpp"

namespace skyshade::session {
namespace {

// A sky state's tick in the timing plot: its colour, and how bad it is (a plot bin shows the
// worst of its brackets).
struct StateTick {
  int severity;
  const char* colour;
};
StateTick state_tick(runtime::SkyState s) {
  switch (s) {
    case runtime::SkyState::Measured: return {0, "#2a2"};
    case runtime::SkyState::Unchanged: return {1, "#88f"};
    case runtime::SkyState::Held: return {2, "#e90"};
    case runtime::SkyState::Stale: return {3, "#d22"};
    case runtime::SkyState::None: break;
  }
  return {4, "#555"};
}


// The caption's line when the plot bins its samples ("" when it does not).
std::string binned_note(std::size_t samples, std::size_t bins, const char* what, const char* each) {
  if (bins >= samples) return "";
  char s[160];
  std::snprintf(s, sizeof s, "%zu %s in %zu bins: each %s", samples, what, bins, each);
  return s;
}

}  // namespace

// Per-bracket time of the two stages (and the states as coloured ticks), as an SVG chart. A long
// session is drawn in plot_bins: per bin its slowest bracket, and the worst state among its ticks.
void write_timing_svg(const std::string& path, const std::vector<runtime::SessionFrame>& frames) {
  const double W = 720, H = 300, left = 60, right = 20, top = 30, bottom = 40;
  const auto work = [](const runtime::SessionFrame& f) { return f.ms_sky + f.ms_recombine; };
  double tmax = 1;
  for (const auto& f : frames) tmax = std::max(tmax, work(f));
  const auto bins = plot_bins(frames.size(), kPlotMaxBins);
  Svg svg(W, H);
  svg.text(left, 18, "per bracket: S_i + sun (blue), recombination (orange), ms; ticks: state", "font-size:13px");
  if (bins.size() < frames.size())
    svg.text(left, H - 20, binned_note(frames.size(), bins.size(), "brackets", "its slowest, and its worst state"), "font-size:11px");
  svg.rect(left, top, W - left - right, H - top - bottom, "fill:none;stroke:#888");
  const std::size_t n = std::max<std::size_t>(bins.size(), 2);
  auto x = [&](std::size_t k) { return left + (W - left - right) * static_cast<double>(k) / static_cast<double>(n - 1); };
  auto y = [&](double ms) { return top + (H - top - bottom) * (1 - ms / tmax); };
  const double tick_w = std::clamp((W - left - right) / static_cast<double>(n) - 1, 1.0, 4.0);
  std::vector<std::pair<double, double>> sky, total;
  for (std::size_t k = 0; k < bins.size(); ++k) {
    std::size_t slowest = bins[k].first, worst = bins[k].first;
    for (std::size_t i = bins[k].first; i < bins[k].second; ++i) {
      if (work(frames[i]) > work(frames[slowest])) slowest = i;
      if (state_tick(frames[i].state).severity > state_tick(frames[worst].state).severity) worst = i;
    }
    sky.emplace_back(x(k), y(frames[slowest].ms_sky));
    total.emplace_back(x(k), y(work(frames[slowest])));
    svg.rect(x(k) - tick_w / 2, H - bottom + 4, tick_w, 10, std::string("fill:") + state_tick(frames[worst].state).colour);
  }
  svg.polyline(sky, "fill:none;stroke:#36c;stroke-width:2");
  svg.polyline(total, "fill:none;stroke:#e80;stroke-width:2");
  char label[64];
  std::snprintf(label, sizeof label, "%.0f ms", tmax);
  svg.text(4, top + 10, label);
  svg.text(4, H - bottom, "0");
  svg.text(left, H - 6, "green measured, blue unchanged (skipped), orange held, red stale, grey none", "font-size:11px");
  svg.save(path);
}

// A long session is drawn in plot_bins: per bin its slowest frame's stack, and the red tick
// where any of the bin's frames had no pose; the pose plot, per bin its largest RMS.
void write_hmd_timing_svg(const std::string& path, const std::vector<HmdFrameRecord>& frames, double budget_ms) {
  const double W = 720, H = 320, left = 60, right = 20, top = 30, bottom = 40;
  const auto work = [](const HmdFrameRecord& f) { return f.ms_sky + f.ms_recombine + f.ms_shade + f.ms_composite; };
  double tmax = budget_ms * 1.2;
  for (const auto& f : frames) tmax = std::max(tmax, work(f));
  const auto bins = plot_bins(frames.size(), kPlotMaxBins);
  Svg svg(W, H);
  svg.text(left, 18, "per HMD frame, ms: S_i+sun (blue), recombination (orange), shading (green), composite (grey)",
           "font-size:12px");
  if (bins.size() < frames.size())
    svg.text(left, H - 20, binned_note(frames.size(), bins.size(), "frames", "its slowest; red if any lost the pose"),
             "font-size:11px");
  svg.rect(left, top, W - left - right, H - top - bottom, "fill:none;stroke:#888");
  const double bw = (W - left - right) / static_cast<double>(std::max<std::size_t>(bins.size(), 1));
  const double gap = bw > 3 ? 1 : 0;
  auto y = [&](double ms) { return top + (H - top - bottom) * (1 - ms / tmax); };
  for (std::size_t k = 0; k < bins.size(); ++k) {
    std::size_t slowest = bins[k].first;
    bool pose_lost = false;
    for (std::size_t i = bins[k].first; i < bins[k].second; ++i) {
      if (work(frames[i]) > work(frames[slowest])) slowest = i;
      pose_lost = pose_lost || !frames[i].pose_ok;
    }
    const HmdFrameRecord& f = frames[slowest];
    double base = 0;
    const std::pair<double, const char*> parts[] = {
        {f.ms_sky, "#36c"}, {f.ms_recombine, "#e80"}, {f.ms_shade, "#2a2"}, {f.ms_composite, "#888"}};
    const double x0 = left + bw * static_cast<double>(k) + gap, w = std::max(bw - 2 * gap, 0.5);
    for (const auto& [ms, colour] : parts) {
      if (ms > 0) svg.rect(x0, y(base + ms), w, y(base) - y(base + ms), std::string("fill:") + colour);
      base += ms;
    }
    if (pose_lost) svg.rect(x0, H - bottom + 4, w, 8, "fill:#d22");
  }
  svg.polyline({{left, y(budget_ms)}, {W - right, y(budget_ms)}}, "fill:none;stroke:#d22;stroke-dasharray:4 3");
  char label[64];
  std::snprintf(label, sizeof label, "%.0f ms", tmax);
  svg.text(4, top + 10, label);
  std::snprintf(label, sizeof label, "%.0f ms budget", budget_ms);
  svg.text(W - right - 110, y(budget_ms) - 4, label, "font-size:11px;fill:#d22");
  svg.text(4, H - bottom, "0");
  svg.text(left, H - 6, "red ticks: no pose (no surveyed tag in view)", "font-size:11px");
  svg.save(path);
}

void write_pose_svg(const std::string& path, const std::vector<HmdFrameRecord>& frames) {
  const double W = 720, H = 220, left = 60, right = 20, top = 30, bottom = 30;
  double vmax = 0.5;
  for (const auto& f : frames) if (f.pose_ok) vmax = std::max(vmax, f.pose_rms_px * 1.2);
  const auto bins = plot_bins(frames.size(), kPlotMaxBins);
  Svg svg(W, H);
  svg.text(left, 18, "HMD pose from surveyed tags: corner reprojection RMS per frame (px)", "font-size:12px");
  if (bins.size() < frames.size())
    svg.text(left, H - 8, binned_note(frames.size(), bins.size(), "frames", "its largest RMS"), "font-size:11px");
  svg.rect(left, top, W - left - right, H - top - bottom, "fill:none;stroke:#888");
  const std::size_t n = std::max<std::size_t>(bins.size(), 2);
  std::vector<std::pair<double, double>> pts;
  for (std::size_t k = 0; k < bins.size(); ++k) {
    double worst = -1;
    for (std::size_t i = bins[k].first; i < bins[k].second; ++i)
      if (frames[i].pose_ok) worst = std::max(worst, frames[i].pose_rms_px);
    if (worst >= 0)
      pts.emplace_back(left + (W - left - right) * static_cast<double>(k) / static_cast<double>(n - 1),
                       top + (H - top - bottom) * (1 - worst / vmax));
  }
  svg.polyline(pts, "fill:none;stroke:#36c;stroke-width:2");
  char label[64];
  std::snprintf(label, sizeof label, "%.2f px", vmax);
  svg.text(4, top + 10, label);
  svg.text(4, H - bottom, "0");
  svg.save(path);
}

namespace {

template <class Get>
StageStats stage_stats(const std::vector<HmdFrameRecord>& hmd_frames, Get get) {
  std::vector<double> v;
  for (const auto& f : hmd_frames)
    if (f.composited) v.push_back(get(f));
  StageStats st;
  if (v.empty()) return st;
  for (double x : v) st.mean += x / static_cast<double>(v.size());
  std::sort(v.begin(), v.end());
  st.p95 = v[std::min(v.size() - 1, static_cast<std::size_t>(std::ceil(0.95 * static_cast<double>(v.size()))) - 1)];
  st.max = v.back();
  return st;
}

}  // namespace

HmdStats hmd_stats(const std::vector<HmdFrameRecord>& hmd_frames) {
  HmdStats h;
  h.sky = stage_stats(hmd_frames, [](const HmdFrameRecord& f) { return f.ms_sky; });
  h.recombine = stage_stats(hmd_frames, [](const HmdFrameRecord& f) { return f.ms_recombine; });
  h.shade = stage_stats(hmd_frames, [](const HmdFrameRecord& f) { return f.ms_shade; });
  h.composite = stage_stats(hmd_frames, [](const HmdFrameRecord& f) { return f.ms_composite; });
  h.work = stage_stats(hmd_frames, [](const HmdFrameRecord& f) { return f.ms_sky + f.ms_recombine + f.ms_shade + f.ms_composite; });
  h.locate = stage_stats(hmd_frames, [](const HmdFrameRecord& f) { return f.ms_locate; });
  h.latency = stage_stats(hmd_frames, [](const HmdFrameRecord& f) { return f.latency_ms; });
  h.sky_wait = stage_stats(hmd_frames, [](const HmdFrameRecord& f) { return f.ms_sky_wait; });
  for (const auto& f : hmd_frames) h.composited += f.composited ? 1 : 0;
  h.latency_shown = latency_stats(hmd_frames);
  return h;
}

LatencyStats latency_stats(const std::vector<HmdFrameRecord>& hmd_frames) {
  std::vector<double> v;
  for (const auto& f : hmd_frames)
    if (f.latency_ms >= 0) v.push_back(f.latency_ms);  // refused frames and replays have none
  LatencyStats st;
  st.frames = v.size();
  if (v.empty()) return st;
  std::sort(v.begin(), v.end());
  const auto quantile = [&](double q) {
    const double pos = q * static_cast<double>(v.size() - 1);
    const std::size_t i = static_cast<std::size_t>(pos);
    const double f = pos - static_cast<double>(i);
    return i + 1 < v.size() ? v[i] * (1 - f) + v[i + 1] * f : v[i];
  };
  for (double x : v) {
    st.mean += x / static_cast<double>(v.size());
    st.over_33_ms += x > 33 ? 1 : 0;
    st.over_50_ms += x > 50 ? 1 : 0;
  }
  st.p50 = quantile(0.5), st.p95 = quantile(0.95), st.p99 = quantile(0.99), st.max = v.back();
  return st;
}

// Each run of brackets with the same state and note is one line, and at most kNoteLines of
// them (a camera that fails every bracket of a long session would fill the report);
// frames.jsonl has every bracket's.
void write_bracket_notes(std::ostringstream& md, const std::vector<runtime::SessionFrame>& frames) {
  constexpr std::size_t kNoteLines = 200;
  std::size_t note_lines = 0, notes_left_out = 0;
  for (std::size_t k = 0; k < frames.size();) {
    std::size_t end = k + 1;
    while (end < frames.size() && frames[end].state == frames[k].state && frames[end].note == frames[k].note) ++end;
    if (!frames[k].note.empty()) {
      if (note_lines++ < kNoteLines) {
        md << "- bracket";
        if (end - k > 1) md << "s " << k << "-" << end - 1;
        else md << " " << k;
        md << " (" << runtime::to_string(frames[k].state) << "): " << frames[k].note << "\n";
      } else {
        notes_left_out += end - k;
      }
    }
    k = end;
  }
  if (notes_left_out > 0) md << "- ... and the notes of " << notes_left_out << " more brackets, in frames.jsonl\n";
}

}  // namespace skyshade::session
