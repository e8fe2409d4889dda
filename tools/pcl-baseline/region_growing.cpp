// PCL's region growing segmentation timed on jumble's recorded frames, as the baseline that
// jumble's perception is compared against.
//
// The pipeline is the one of PCL's region-growing tutorial: normals from the k = 30 nearest
// neighbours (KdTree), then pcl::RegionGrowing with 30 neighbours, a smoothness threshold of
// 3 degrees and a curvature threshold of 1.0, clusters of 50 to 1,000,000 points. It runs on
// three versions of each cloud:
//
//   full       every valid point of the frame (PCL needs the NaN returns removed first);
//   workspace  the points inside the sidecar's workspace box (world frame);
//   pile       the workspace points above the table (table_z plus a margin), which is what
//              jumble's segmentation sees after its own preprocessing.
//
// Each stage is timed separately (median over the repetitions). The crop is reported but left
// out of the total: it stands for preprocessing, which jumble times as a stage of its own.

#include <pcl/PCLPointCloud2.h>
#include <pcl/conversions.h>
#include <pcl/features/normal_3d.h>
#include <pcl/filters/crop_box.h>
#include <pcl/filters/filter.h>
#include <pcl/io/pcd_io.h>
#include <pcl/point_types.h>
#include <pcl/search/kdtree.h>
#include <pcl/segmentation/region_growing.h>

#include <boost/property_tree/json_parser.hpp>
#include <boost/property_tree/ptree.hpp>

#include <time.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <limits>
#include <optional>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace {

using Point = pcl::PointXYZ;
using Cloud = pcl::PointCloud<Point>;
using Normals = pcl::PointCloud<pcl::Normal>;
// A world-frame box (min, max); none means "every finite point".
using Box = std::optional<std::pair<Eigen::Vector3f, Eigen::Vector3f>>;

// The tutorial's parameters.
constexpr int kNormalNeighbours = 30;
constexpr unsigned kGrowingNeighbours = 30;
constexpr pcl::uindex_t kMinClusterSize = 50;
constexpr pcl::uindex_t kMaxClusterSize = 1000000;
constexpr float kSmoothnessDeg = 3.0f;
constexpr float kCurvatureThreshold = 1.0f;

struct Options {
  int repetitions = 5;
  // jumble's default `plane_margin`: points this close above the table are table.
  float table_margin = 0.005f;
  std::string jsonl_path;
  std::vector<std::string> files;
};

// What the program needs from `NAME.pcd.json` (format jumble-pcd-sidecar/1).
struct Sidecar {
  Eigen::Affine3f world_from_camera = Eigen::Affine3f::Identity();
  Eigen::Vector3f workspace_min;
  Eigen::Vector3f workspace_max;
  std::optional<float> table_z;
};

// Wall time, and the CPU time of the (single) thread that did the work: on a shared machine
// the wall time includes waiting for a core, the CPU time does not.
struct StageTimes {
  double crop_ms = 0.0;
  double normals_ms = 0.0;
  double growing_ms = 0.0;
  double normals_cpu_ms = 0.0;
  double growing_cpu_ms = 0.0;
};

struct VariantResult {
  std::string variant;
  size_t points = 0;
  size_t clusters = 0;
  size_t clustered_points = 0;
  StageTimes median;
};

struct CloudInfo {
  std::string file;
  uint32_t width = 0;
  uint32_t height = 0;
  size_t points = 0;
  size_t valid = 0;
};

[[noreturn]] void usage_error(const std::string& message) {
  std::cerr << "region_growing: " << message << "\n"
            << "usage: region_growing [--reps N] [--table-margin M] [--jsonl FILE] FILE.pcd...\n";
  std::exit(2);
}

Options parse_options(int argc, char** argv) {
  Options options;
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) usage_error(arg + " needs a value");
      return argv[++i];
    };
    if (arg == "--reps") {
      const std::string v = value();
      try {
        options.repetitions = std::stoi(v);
      } catch (const std::exception&) {
        usage_error("--reps must be a whole number, got " + v);
      }
      if (options.repetitions < 1) usage_error("--reps must be at least 1, got " + v);
    } else if (arg == "--table-margin") {
      const std::string v = value();
      try {
        options.table_margin = std::stof(v);
      } catch (const std::exception&) {
        usage_error("--table-margin must be a number of metres, got " + v);
      }
      if (!std::isfinite(options.table_margin) || options.table_margin < 0.0f)
        usage_error("--table-margin must be a non-negative number of metres, got " + v);
    } else if (arg == "--jsonl") {
      options.jsonl_path = value();
    } else if (arg.rfind("--", 0) == 0) {
      usage_error("unknown option " + arg);
    } else {
      options.files.push_back(arg);
    }
  }
  if (options.files.empty()) usage_error("no PCD files given");
  return options;
}

std::vector<float> numbers_of(const boost::property_tree::ptree& tree, const std::string& key,
                              size_t want) {
  std::vector<float> out;
  for (const auto& child : tree.get_child(key)) out.push_back(child.second.get_value<float>());
  if (out.size() != want)
    throw std::runtime_error(key + " has " + std::to_string(out.size()) + " numbers, want " +
                             std::to_string(want));
  for (float v : out)
    if (!std::isfinite(v)) throw std::runtime_error(key + " holds a non-finite number");
  return out;
}

Sidecar read_sidecar(const std::string& pcd_path) {
  const std::string path = pcd_path + ".json";
  boost::property_tree::ptree tree;
  try {
    boost::property_tree::read_json(path, tree);
    if (tree.get<std::string>("format") != "jumble-pcd-sidecar/1")
      throw std::runtime_error("format is not jumble-pcd-sidecar/1");
    Sidecar sidecar;
    // Row-major 3x4 [R | t], mapping camera-frame points into the world frame.
    const auto m = numbers_of(tree, "world_from_camera.m", 12);
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 4; ++c) sidecar.world_from_camera.matrix()(r, c) = m[r * 4 + c];
    const auto lo = numbers_of(tree, "workspace.min", 3);
    const auto hi = numbers_of(tree, "workspace.max", 3);
    sidecar.workspace_min = Eigen::Vector3f(lo[0], lo[1], lo[2]);
    sidecar.workspace_max = Eigen::Vector3f(hi[0], hi[1], hi[2]);
    // JSON has no NaN: an unknown table height is `null`.
    const std::string table = tree.get<std::string>("table_z");
    if (table != "null" && !table.empty()) sidecar.table_z = tree.get<float>("table_z");
    return sidecar;
  } catch (const boost::property_tree::json_parser_error& e) {
    // Its what() repeats the path; the message alone is the reason.
    throw std::runtime_error(path + ": " + e.message() +
                             " (the sidecar holds the workspace box and world_from_camera)");
  } catch (const std::exception& e) {
    throw std::runtime_error(path + ": " + e.what());
  }
}

// jumble writes binary organized PCD with fields x y z rgb (F4) and, in simulation, label
// (U2); invalid returns are NaN. PCL reads that as it is; only x y z are used here.
Cloud::Ptr read_cloud(const std::string& path, CloudInfo& info) {
  pcl::PCLPointCloud2 blob;
  if (pcl::io::loadPCDFile(path, blob) != 0)
    throw std::runtime_error(path + ": PCL cannot read it (its reason is printed above)");
  for (const char* field : {"x", "y", "z"}) {
    const bool found = std::any_of(blob.fields.begin(), blob.fields.end(),
                                   [&](const pcl::PCLPointField& f) { return f.name == field; });
    if (!found) throw std::runtime_error(path + ": no field " + field);
  }
  auto cloud = std::make_shared<Cloud>();
  pcl::fromPCLPointCloud2(blob, *cloud);
  info.file = path;
  info.width = cloud->width;
  info.height = cloud->height;
  info.points = cloud->size();
  info.valid = std::count_if(cloud->begin(), cloud->end(),
                             [](const Point& p) { return pcl::isFinite(p); });
  return cloud;
}

double elapsed_ms(std::chrono::steady_clock::time_point since) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - since)
      .count();
}

double thread_cpu_ms() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return static_cast<double>(t.tv_sec) * 1e3 + static_cast<double>(t.tv_nsec) * 1e-6;
}

double median(std::vector<double> values) {
  std::sort(values.begin(), values.end());
  const size_t n = values.size();
  return n % 2 == 1 ? values[n / 2] : 0.5 * (values[n / 2 - 1] + values[n / 2]);
}

// The points of `cloud` (camera frame, kept so) whose world-frame position lies in `box`.
Cloud::Ptr crop(const Cloud::Ptr& cloud, const Sidecar& sidecar, const Box& box) {
  auto out = std::make_shared<Cloud>();
  if (!box) {
    pcl::Indices kept;
    pcl::removeNaNFromPointCloud(*cloud, *out, kept);
    return out;
  }
  pcl::CropBox<Point> filter;
  filter.setInputCloud(cloud);
  filter.setTransform(sidecar.world_from_camera);
  filter.setMin(Eigen::Vector4f(box->first.x(), box->first.y(), box->first.z(), 1.0f));
  filter.setMax(Eigen::Vector4f(box->second.x(), box->second.y(), box->second.z(), 1.0f));
  filter.filter(*out);
  return out;
}

struct Segmentation {
  StageTimes times;
  size_t clusters = 0;
  size_t clustered_points = 0;
};

Segmentation segment(const Cloud::Ptr& points) {
  Segmentation result;
  auto tree = std::make_shared<pcl::search::KdTree<Point>>();
  auto normals = std::make_shared<Normals>();

  auto start = std::chrono::steady_clock::now();
  double cpu_start = thread_cpu_ms();
  pcl::NormalEstimation<Point, pcl::Normal> estimation;
  estimation.setSearchMethod(tree);
  estimation.setInputCloud(points);
  estimation.setKSearch(kNormalNeighbours);
  estimation.compute(*normals);
  result.times.normals_ms = elapsed_ms(start);
  result.times.normals_cpu_ms = thread_cpu_ms() - cpu_start;

  start = std::chrono::steady_clock::now();
  cpu_start = thread_cpu_ms();
  pcl::RegionGrowing<Point, pcl::Normal> growing;
  growing.setMinClusterSize(kMinClusterSize);
  growing.setMaxClusterSize(kMaxClusterSize);
  growing.setSearchMethod(tree);
  growing.setNumberOfNeighbours(kGrowingNeighbours);
  growing.setInputCloud(points);
  growing.setInputNormals(normals);
  growing.setSmoothnessThreshold(kSmoothnessDeg / 180.0f * static_cast<float>(M_PI));
  growing.setCurvatureThreshold(kCurvatureThreshold);
  std::vector<pcl::PointIndices> clusters;
  growing.extract(clusters);
  result.times.growing_ms = elapsed_ms(start);
  result.times.growing_cpu_ms = thread_cpu_ms() - cpu_start;

  result.clusters = clusters.size();
  for (const auto& c : clusters) result.clustered_points += c.indices.size();
  return result;
}

// The median of every stage separately over the repetitions.
StageTimes median_times(const std::vector<StageTimes>& runs) {
  auto of = [&](double StageTimes::*stage) {
    std::vector<double> values;
    for (const auto& r : runs) values.push_back(r.*stage);
    return median(values);
  };
  return {of(&StageTimes::crop_ms), of(&StageTimes::normals_ms), of(&StageTimes::growing_ms),
          of(&StageTimes::normals_cpu_ms), of(&StageTimes::growing_cpu_ms)};
}

VariantResult run_variant(const std::string& name, const Cloud::Ptr& cloud, const Sidecar& sidecar,
                          const Box& box, int repetitions) {
  VariantResult result;
  result.variant = name;
  std::vector<StageTimes> runs;
  for (int rep = 0; rep < repetitions; ++rep) {
    const auto start = std::chrono::steady_clock::now();
    const Cloud::Ptr points = crop(cloud, sidecar, box);
    const double crop_ms = elapsed_ms(start);
    result.points = points->size();
    // Fewer points than the neighbourhood size leave nothing to segment.
    Segmentation s;
    if (points->size() > static_cast<size_t>(kNormalNeighbours)) s = segment(points);
    s.times.crop_ms = crop_ms;
    runs.push_back(s.times);
    result.clusters = s.clusters;
    result.clustered_points = s.clustered_points;
  }
  result.median = median_times(runs);
  return result;
}

std::string json_string(const std::string& s) {
  std::string out = "\"";
  for (char c : s) {
    if (c == '"' || c == '\\') out += '\\';
    out += c;
  }
  return out + "\"";
}

std::string fixed(double v) {
  char buffer[32];
  std::snprintf(buffer, sizeof buffer, "%.3f", v);
  return buffer;
}

void print_result(const CloudInfo& info, const VariantResult& r, int repetitions,
                  std::ostream* jsonl) {
  const StageTimes& t = r.median;
  const double total = t.normals_ms + t.growing_ms;
  const double total_cpu = t.normals_cpu_ms + t.growing_cpu_ms;
  std::printf("  %-9s points %6zu  crop %6.1f ms  normals %7.1f ms  growing %7.1f ms  "
              "total %7.1f ms (cpu %7.1f)  clusters %4zu (%zu points)\n",
              r.variant.c_str(), r.points, t.crop_ms, t.normals_ms, t.growing_ms, total,
              total_cpu, r.clusters, r.clustered_points);
  if (!jsonl) return;
  *jsonl << "{\"file\":" << json_string(info.file) << ",\"variant\":" << json_string(r.variant)
         << ",\"width\":" << info.width << ",\"height\":" << info.height
         << ",\"cloud_points\":" << info.points << ",\"valid_points\":" << info.valid
         << ",\"points\":" << r.points << ",\"repetitions\":" << repetitions
         << ",\"crop_ms\":" << fixed(t.crop_ms) << ",\"normals_ms\":" << fixed(t.normals_ms)
         << ",\"region_growing_ms\":" << fixed(t.growing_ms) << ",\"total_ms\":" << fixed(total)
         << ",\"normals_cpu_ms\":" << fixed(t.normals_cpu_ms)
         << ",\"region_growing_cpu_ms\":" << fixed(t.growing_cpu_ms)
         << ",\"total_cpu_ms\":" << fixed(total_cpu) << ",\"clusters\":" << r.clusters
         << ",\"clustered_points\":" << r.clustered_points << "}\n";
}

// The median over the clouds of each cloud's median.
void print_summary(const std::string& variant, const std::vector<VariantResult>& results,
                   std::ostream* jsonl) {
  std::vector<double> points, normals, growing, total, normals_cpu, growing_cpu, total_cpu;
  for (const auto& r : results) {
    if (r.variant != variant) continue;
    const StageTimes& t = r.median;
    points.push_back(static_cast<double>(r.points));
    normals.push_back(t.normals_ms);
    growing.push_back(t.growing_ms);
    total.push_back(t.normals_ms + t.growing_ms);
    normals_cpu.push_back(t.normals_cpu_ms);
    growing_cpu.push_back(t.growing_cpu_ms);
    total_cpu.push_back(t.normals_cpu_ms + t.growing_cpu_ms);
  }
  if (points.empty()) return;
  std::printf("median of %zu clouds  %-9s points %6.0f  normals %7.1f ms  growing %7.1f ms  "
              "total %7.1f ms (cpu %7.1f)\n",
              points.size(), variant.c_str(), median(points), median(normals), median(growing),
              median(total), median(total_cpu));
  if (!jsonl) return;
  *jsonl << "{\"summary\":true,\"variant\":" << json_string(variant)
         << ",\"clouds\":" << points.size() << ",\"points\":" << fixed(median(points))
         << ",\"normals_ms\":" << fixed(median(normals))
         << ",\"region_growing_ms\":" << fixed(median(growing))
         << ",\"total_ms\":" << fixed(median(total))
         << ",\"normals_cpu_ms\":" << fixed(median(normals_cpu))
         << ",\"region_growing_cpu_ms\":" << fixed(median(growing_cpu))
         << ",\"total_cpu_ms\":" << fixed(median(total_cpu)) << "}\n";
}

}  // namespace

int main(int argc, char** argv) {
  const Options options = parse_options(argc, argv);
  std::ofstream jsonl_file;
  std::ostream* jsonl = nullptr;
  if (!options.jsonl_path.empty()) {
    jsonl_file.open(options.jsonl_path);
    if (!jsonl_file) usage_error("cannot write " + options.jsonl_path);
    jsonl = &jsonl_file;
  }
  std::vector<VariantResult> results;
  try {
    for (const auto& file : options.files) {
      CloudInfo info;
      const Cloud::Ptr cloud = read_cloud(file, info);
      const Sidecar sidecar = read_sidecar(file);
      std::printf("%s: %u x %u (%s), %zu points, %zu valid\n", file.c_str(), info.width,
                  info.height, cloud->isOrganized() ? "organized" : "unorganized", info.points,
                  info.valid);
      std::vector<std::pair<std::string, Box>> variants = {
          {"full", std::nullopt},
          {"workspace", std::make_pair(sidecar.workspace_min, sidecar.workspace_max)}};
      if (sidecar.table_z) {
        Eigen::Vector3f floor = sidecar.workspace_min;
        floor.z() = std::max(floor.z(), *sidecar.table_z + options.table_margin);
        variants.emplace_back("pile", std::make_pair(floor, sidecar.workspace_max));
      }
      for (const auto& [name, box] : variants) {
        results.push_back(run_variant(name, cloud, sidecar, box, options.repetitions));
        print_result(info, results.back(), options.repetitions, jsonl);
      }
      std::fflush(stdout);
    }
  } catch (const std::exception& e) {
    std::cerr << "region_growing: " << e.what() << "\n";
    return 2;
  }
  for (const char* variant : {"full", "workspace", "pile"}) print_summary(variant, results, jsonl);
  return 0;
}
