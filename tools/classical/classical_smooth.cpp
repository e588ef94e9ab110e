// classical_smooth: classical point-cloud smoothing on a PLY cloud.
//
// A reference tool for comparing hybridpf with what a user tuning classical
// filters by hand would get. It is NOT a dependency of the product.
//
//   classical_smooth METHOD IN.ply OUT.ply [options]
//
//   jet        CGAL::jet_smooth_point_set           --k 30 --passes 1
//   bilateral  CGAL::jet_estimate_normals (k, unoriented) then
//              CGAL::bilateral_smooth_point_set     --k 30 --sharpness 25 --passes 3
//              [--orient 1: orient the normals with CGAL::mst_orient_normals first]
//   mls        pcl::MovingLeastSquares, order 2, no upsampling,
//              radius = radius-mult x mean NN spacing   --radius-mult 5
//
//   common:    --threads N   (0 = all cores; default 0)
//
// Input: PLY (ascii, binary_little_endian or binary_big_endian) whose vertex
// element has float or double (any numeric type, in fact) x, y, z; other
// properties and elements are read past and dropped.
// Output: binary_little_endian PLY, vertex element only, float64 x, y, z,
// exactly the input's points in the input's order.
// stderr: one line "elapsed_s=<seconds>" for the smoothing itself (file I/O
// excluded; normal estimation for bilateral and the spacing estimate for mls
// included, since they are part of the method), plus a few details.
// Exit status: 0 ok, 1 runtime failure (I/O, bad PLY, ...), 2 usage error.

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <iostream>
#include <iterator>
#include <limits>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <tuple>
#include <utility>
#include <vector>

#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/bilateral_smooth_point_set.h>
#include <CGAL/jet_estimate_normals.h>
#include <CGAL/jet_smooth_point_set.h>
#include <CGAL/mst_orient_normals.h>
#include <CGAL/property_map.h>

#ifdef CGAL_LINKED_WITH_TBB
#include <tbb/global_control.h>
#include <memory>
typedef CGAL::Parallel_tag Concurrency_tag;
static const char* kConcurrency = "parallel (TBB)";
#else
typedef CGAL::Sequential_tag Concurrency_tag;
static const char* kConcurrency = "sequential";
#endif

#include <pcl/kdtree/kdtree_flann.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl/search/kdtree.h>
#include <pcl/surface/mls.h>

namespace {

struct Xyz {
  double x, y, z;
};

// --------------------------------------------------------------------------
// PLY reading
// --------------------------------------------------------------------------

enum class Fmt { Ascii, BinLE, BinBE };

struct PlyProp {
  std::string name;
  bool is_list = false;
  std::string type;        // scalar type (or list item type)
  std::string count_type;  // list count type
};

struct PlyElem {
  std::string name;
  std::size_t count = 0;
  std::vector<PlyProp> props;
};

std::size_t type_size(const std::string& t) {
  if (t == "char" || t == "uchar" || t == "int8" || t == "uint8") return 1;
  if (t == "short" || t == "ushort" || t == "int16" || t == "uint16") return 2;
  if (t == "int" || t == "uint" || t == "int32" || t == "uint32" || t == "float" || t == "float32") return 4;
  if (t == "double" || t == "float64") return 8;
  throw std::runtime_error("unknown PLY property type '" + t + "'");
}

bool host_is_little_endian() {
  const std::uint16_t one = 1;
  unsigned char b;
  std::memcpy(&b, &one, 1);
  return b == 1;
}

// Decodes one binary scalar of type t at p (byte order given by swap).
double decode(const unsigned char* p, const std::string& t, bool swap) {
  unsigned char buf[8];
  const std::size_t n = type_size(t);
  for (std::size_t i = 0; i < n; ++i) buf[i] = swap ? p[n - 1 - i] : p[i];
  if (t == "char" || t == "int8") { std::int8_t v; std::memcpy(&v, buf, 1); return v; }
  if (t == "uchar" || t == "uint8") { std::uint8_t v; std::memcpy(&v, buf, 1); return v; }
  if (t == "short" || t == "int16") { std::int16_t v; std::memcpy(&v, buf, 2); return v; }
  if (t == "ushort" || t == "uint16") { std::uint16_t v; std::memcpy(&v, buf, 2); return v; }
  if (t == "int" || t == "int32") { std::int32_t v; std::memcpy(&v, buf, 4); return v; }
  if (t == "uint" || t == "uint32") { std::uint32_t v; std::memcpy(&v, buf, 4); return v; }
  if (t == "float" || t == "float32") { float v; std::memcpy(&v, buf, 4); return v; }
  double v;
  std::memcpy(&v, buf, 8);
  return v;
}

std::vector<Xyz> read_ply(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error("cannot open input '" + path + "': " + std::strerror(errno));

  std::string line;
  auto getline_trim = [&](std::string& l) -> bool {
    if (!std::getline(in, l)) return false;
    if (!l.empty() && l.back() == '\r') l.pop_back();
    return true;
  };
  if (!getline_trim(line) || line != "ply") throw std::runtime_error("'" + path + "' is not a PLY file (no 'ply' magic)");

  Fmt fmt = Fmt::Ascii;
  bool have_format = false;
  std::vector<PlyElem> elems;
  for (;;) {
    if (!getline_trim(line)) throw std::runtime_error("'" + path + "': PLY header has no end_header");
    std::istringstream ls(line);
    std::string kw;
    ls >> kw;
    if (kw.empty() || kw == "comment" || kw == "obj_info") continue;
    if (kw == "end_header") break;
    if (kw == "format") {
      std::string f, ver;
      ls >> f >> ver;
      if (f == "ascii") fmt = Fmt::Ascii;
      else if (f == "binary_little_endian") fmt = Fmt::BinLE;
      else if (f == "binary_big_endian") fmt = Fmt::BinBE;
      else throw std::runtime_error("'" + path + "': unknown PLY format '" + f + "'");
      have_format = true;
    } else if (kw == "element") {
      PlyElem e;
      long long c = -1;
      ls >> e.name >> c;
      if (!ls || c < 0) throw std::runtime_error("'" + path + "': bad PLY element line: " + line);
      e.count = static_cast<std::size_t>(c);
      elems.push_back(e);
    } else if (kw == "property") {
      if (elems.empty()) throw std::runtime_error("'" + path + "': PLY property before any element");
      PlyProp p;
      std::string t;
      ls >> t;
      if (t == "list") {
        p.is_list = true;
        ls >> p.count_type >> p.type >> p.name;
        type_size(p.count_type);
      } else {
        p.type = t;
        ls >> p.name;
      }
      if (!ls) throw std::runtime_error("'" + path + "': bad PLY property line: " + line);
      type_size(p.type);  // validates the type
      elems.back().props.push_back(p);
    } else {
      throw std::runtime_error("'" + path + "': unexpected PLY header line: " + line);
    }
  }
  if (!have_format) throw std::runtime_error("'" + path + "': PLY header has no format line");

  std::size_t vi = elems.size();
  for (std::size_t i = 0; i < elems.size(); ++i)
    if (elems[i].name == "vertex") { vi = i; break; }
  if (vi == elems.size()) throw std::runtime_error("'" + path + "': PLY has no 'vertex' element");
  int ix = -1, iy = -1, iz = -1;
  for (std::size_t j = 0; j < elems[vi].props.size(); ++j) {
    const PlyProp& p = elems[vi].props[j];
    if (p.is_list) continue;
    if (p.name == "x") ix = static_cast<int>(j);
    if (p.name == "y") iy = static_cast<int>(j);
    if (p.name == "z") iz = static_cast<int>(j);
  }
  if (ix < 0 || iy < 0 || iz < 0)
    throw std::runtime_error("'" + path + "': vertex element lacks scalar x, y and z properties");

  std::vector<Xyz> pts(elems[vi].count);
  auto truncated = [&](const std::string& what) {
    return std::runtime_error("'" + path + "': PLY body ends early (in " + what + ")");
  };

  if (fmt == Fmt::Ascii) {
    // Elements before the vertex element are read past token by token.
    for (std::size_t ei = 0; ei <= vi; ++ei) {
      const PlyElem& e = elems[ei];
      for (std::size_t r = 0; r < e.count; ++r) {
        double vals[3] = {0, 0, 0};
        for (std::size_t j = 0; j < e.props.size(); ++j) {
          const PlyProp& p = e.props[j];
          if (p.is_list) {
            double c;
            if (!(in >> c) || c < 0) throw truncated(e.name);
            for (long long k = 0; k < static_cast<long long>(c); ++k) {
              std::string tok;
              if (!(in >> tok)) throw truncated(e.name);
            }
          } else {
            std::string tok;
            if (!(in >> tok)) throw truncated(e.name);
            if (ei == vi && (static_cast<int>(j) == ix || static_cast<int>(j) == iy || static_cast<int>(j) == iz)) {
              char* end = nullptr;
              const double v = std::strtod(tok.c_str(), &end);
              if (end == tok.c_str() || *end != '\0')
                throw std::runtime_error("'" + path + "': bad number '" + tok + "' in vertex " + std::to_string(r));
              vals[static_cast<int>(j) == ix ? 0 : static_cast<int>(j) == iy ? 1 : 2] = v;
            }
          }
        }
        if (ei == vi) pts[r] = {vals[0], vals[1], vals[2]};
      }
    }
  } else {
    const bool swap = (fmt == Fmt::BinLE) != host_is_little_endian();
    std::vector<unsigned char> buf(8);
    auto read_bytes = [&](std::size_t n, const std::string& what) {
      if (buf.size() < n) buf.resize(n);
      if (!in.read(reinterpret_cast<char*>(buf.data()), static_cast<std::streamsize>(n))) throw truncated(what);
    };
    for (std::size_t ei = 0; ei <= vi; ++ei) {
      const PlyElem& e = elems[ei];
      // Fast path: fixed-size records (no lists) are read in one go.
      bool fixed = true;
      std::size_t rec = 0;
      std::vector<std::size_t> offs;
      for (const PlyProp& p : e.props) {
        if (p.is_list) fixed = false;
        offs.push_back(rec);
        rec += p.is_list ? 0 : type_size(p.type);
      }
      if (fixed) {
        std::vector<unsigned char> body(rec * e.count);
        if (!body.empty() && !in.read(reinterpret_cast<char*>(body.data()), static_cast<std::streamsize>(body.size())))
          throw truncated(e.name);
        if (ei == vi) {
          for (std::size_t r = 0; r < e.count; ++r) {
            const unsigned char* b = body.data() + r * rec;
            pts[r] = {decode(b + offs[ix], e.props[ix].type, swap), decode(b + offs[iy], e.props[iy].type, swap),
                      decode(b + offs[iz], e.props[iz].type, swap)};
          }
        }
        continue;
      }
      for (std::size_t r = 0; r < e.count; ++r) {
        double vals[3] = {0, 0, 0};
        for (std::size_t j = 0; j < e.props.size(); ++j) {
          const PlyProp& p = e.props[j];
          if (p.is_list) {
            read_bytes(type_size(p.count_type), e.name);
            const double c = decode(buf.data(), p.count_type, swap);
            if (c < 0) throw std::runtime_error("'" + path + "': negative list count in element " + e.name);
            const std::size_t n = static_cast<std::size_t>(c) * type_size(p.type);
            if (n) read_bytes(n, e.name);
          } else {
            read_bytes(type_size(p.type), e.name);
            const int jj = static_cast<int>(j);
            if (ei == vi && (jj == ix || jj == iy || jj == iz))
              vals[jj == ix ? 0 : jj == iy ? 1 : 2] = decode(buf.data(), p.type, swap);
          }
        }
        if (ei == vi) pts[r] = {vals[0], vals[1], vals[2]};
      }
    }
  }
  for (std::size_t i = 0; i < pts.size(); ++i)
    if (!std::isfinite(pts[i].x) || !std::isfinite(pts[i].y) || !std::isfinite(pts[i].z))
      throw std::runtime_error("'" + path + "': vertex " + std::to_string(i) + " has a non-finite coordinate");
  return pts;
}

void write_ply(const std::string& path, const std::vector<Xyz>& pts) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) throw std::runtime_error("cannot create output '" + path + "': " + std::strerror(errno));
  out << "ply\nformat binary_little_endian 1.0\ncomment written by classical_smooth\nelement vertex " << pts.size()
      << "\nproperty double x\nproperty double y\nproperty double z\nend_header\n";
  const bool swap = !host_is_little_endian();
  std::vector<unsigned char> body(pts.size() * 24);
  for (std::size_t i = 0; i < pts.size(); ++i) {
    const double v[3] = {pts[i].x, pts[i].y, pts[i].z};
    for (int c = 0; c < 3; ++c) {
      unsigned char b[8];
      std::memcpy(b, &v[c], 8);
      if (swap) std::reverse(b, b + 8);
      std::memcpy(body.data() + i * 24 + c * 8, b, 8);
    }
  }
  out.write(reinterpret_cast<const char*>(body.data()), static_cast<std::streamsize>(body.size()));
  out.close();
  if (!out) throw std::runtime_error("failed writing output '" + path + "'");
}

// --------------------------------------------------------------------------
// Methods
// --------------------------------------------------------------------------

typedef CGAL::Exact_predicates_inexact_constructions_kernel Kernel;
typedef Kernel::Point_3 Point;
typedef Kernel::Vector_3 Vector;
typedef std::pair<Point, Vector> PointVectorPair;

struct Options {
  unsigned k = 30;
  int passes = -1;  // method default when < 0
  double sharpness = 25.0;
  double radius_mult = 5.0;
  unsigned threads = 0;
  bool orient = false;  // bilateral: orient the jet normals with mst_orient_normals
};

void smooth_jet(std::vector<Xyz>& pts, const Options& o) {
  std::vector<Point> p;
  p.reserve(pts.size());
  for (const Xyz& q : pts) p.emplace_back(q.x, q.y, q.z);
  for (int i = 0; i < o.passes; ++i) CGAL::jet_smooth_point_set<Concurrency_tag>(p, o.k);
  // jet_smooth_point_set moves the points in place: order and count are kept.
  for (std::size_t i = 0; i < pts.size(); ++i) pts[i] = {p[i].x(), p[i].y(), p[i].z()};
}

void smooth_bilateral(std::vector<Xyz>& pts, const Options& o, std::size_t& unoriented) {
  std::vector<PointVectorPair> p;
  p.reserve(pts.size());
  for (const Xyz& q : pts) p.emplace_back(Point(q.x, q.y, q.z), Vector(0, 0, 0));
  const auto pm = CGAL::First_of_pair_property_map<PointVectorPair>();
  const auto nm = CGAL::Second_of_pair_property_map<PointVectorPair>();
  // Normals from a jet fit on the same k neighbours. By default they are NOT
  // oriented (as asked for the reference grid). Note that the bilateral
  // weight exp(-(1 - n_i.n_j)^2 / (1 - cos sharpness)^2) is ~0 for a neighbour
  // whose normal points the other way, so with unoriented normals a point
  // only averages over the neighbours that happen to share its normal's sign;
  // --orient 1 orients them first with CGAL::mst_orient_normals.
  CGAL::jet_estimate_normals<Concurrency_tag>(p, o.k, CGAL::parameters::point_map(pm).normal_map(nm));
  unoriented = 0;
  if (o.orient) {
    // mst_orient_normals partitions (reorders) its range, so run it on a copy
    // that carries each point's index and scatter the normals back.
    typedef std::tuple<Point, Vector, std::size_t> Pwni;
    std::vector<Pwni> q;
    q.reserve(p.size());
    for (std::size_t i = 0; i < p.size(); ++i) q.emplace_back(p[i].first, p[i].second, i);
    const auto first_unoriented = CGAL::mst_orient_normals(
        q, o.k,
        CGAL::parameters::point_map(CGAL::Nth_of_tuple_property_map<0, Pwni>())
            .normal_map(CGAL::Nth_of_tuple_property_map<1, Pwni>()));
    unoriented = static_cast<std::size_t>(std::distance(first_unoriented, q.end()));
    for (const Pwni& t : q) p[std::get<2>(t)].second = std::get<1>(t);  // unoriented ones keep their jet normal
  }
  for (int i = 0; i < o.passes; ++i) {
    const double err = CGAL::bilateral_smooth_point_set<Concurrency_tag>(
        p, o.k, CGAL::parameters::point_map(pm).normal_map(nm).sharpness_angle(o.sharpness));
    if (!std::isfinite(err)) throw std::runtime_error("bilateral_smooth_point_set returned a non-finite error");
  }
  // In place: order and count are kept.
  for (std::size_t i = 0; i < pts.size(); ++i) pts[i] = {p[i].first.x(), p[i].first.y(), p[i].first.z()};
}

void smooth_mls(std::vector<Xyz>& pts, const Options& o) {
  // PCL works in float: centre the cloud (in double) first so that clouds far
  // from the origin keep their precision, and apply the result as a
  // displacement to the double-precision input.
  double cx = 0, cy = 0, cz = 0;
  for (const Xyz& q : pts) { cx += q.x; cy += q.y; cz += q.z; }
  const double n = static_cast<double>(pts.size());
  cx /= n; cy /= n; cz /= n;
  pcl::PointCloud<pcl::PointXYZ>::Ptr cloud(new pcl::PointCloud<pcl::PointXYZ>);
  cloud->resize(pts.size());
  for (std::size_t i = 0; i < pts.size(); ++i)
    (*cloud)[i] = pcl::PointXYZ(static_cast<float>(pts[i].x - cx), static_cast<float>(pts[i].y - cy),
                                static_cast<float>(pts[i].z - cz));
  cloud->width = static_cast<std::uint32_t>(pts.size());
  cloud->height = 1;
  cloud->is_dense = true;

  // Mean nearest-neighbour spacing with a kd-tree (k = 2: the point itself
  // and its nearest other point; with duplicates the second distance is 0,
  // which is the right answer too).
  pcl::search::KdTree<pcl::PointXYZ>::Ptr tree(new pcl::search::KdTree<pcl::PointXYZ>);
  tree->setInputCloud(cloud);
  double spacing_sum = 0;
  pcl::Indices nn(2);
  std::vector<float> d2(2);
  for (std::size_t i = 0; i < pts.size(); ++i) {
    if (tree->nearestKSearch((*cloud)[i], 2, nn, d2) < 2) throw std::runtime_error("kd-tree search failed");
    spacing_sum += std::sqrt(static_cast<double>(d2[1]));
  }
  const double spacing = spacing_sum / n;
  const double radius = o.radius_mult * spacing;
  if (!(radius > 0)) throw std::runtime_error("mean nearest-neighbour spacing is 0 (all points coincide?)");

  pcl::MovingLeastSquares<pcl::PointXYZ, pcl::PointXYZ> mls;
  mls.setInputCloud(cloud);
  mls.setSearchMethod(tree);
  mls.setPolynomialOrder(2);
  mls.setSearchRadius(radius);  // also sets the Gaussian weight parameter to radius^2
  mls.setComputeNormals(false);
  mls.setUpsamplingMethod(pcl::MovingLeastSquares<pcl::PointXYZ, pcl::PointXYZ>::NONE);
  mls.setProjectionMethod(pcl::MLSResult::SIMPLE);
  mls.setNumberOfThreads(o.threads);
  pcl::PointCloud<pcl::PointXYZ> out;
  mls.process(out);

  // Point order/count: PCL's MLS (1.13) emits one point per input point that
  // has >= 3 neighbours within the radius and silently drops the others, and
  // with OpenMP (threads > 1) it concatenates per-thread buffers, so the
  // output is NOT in input order. getCorrespondingIndices() gives, for each
  // output point, its input index; we scatter the projections back to input
  // order and keep the original point wherever MLS produced none (or a
  // non-finite one).
  const pcl::PointIndicesPtr corr = mls.getCorrespondingIndices();
  if (!corr || corr->indices.size() != out.size())
    throw std::runtime_error("MLS returned " + std::to_string(out.size()) + " points but " +
                             std::to_string(corr ? corr->indices.size() : 0) + " corresponding indices");
  std::vector<char> done(pts.size(), 0);
  std::size_t moved = 0, duplicate = 0;
  for (std::size_t j = 0; j < out.size(); ++j) {
    const auto idx = corr->indices[j];
    if (idx < 0 || static_cast<std::size_t>(idx) >= pts.size())
      throw std::runtime_error("MLS returned an out-of-range corresponding index");
    const pcl::PointXYZ& q = out[j];
    if (!std::isfinite(q.x) || !std::isfinite(q.y) || !std::isfinite(q.z)) continue;
    if (done[idx]) { ++duplicate; continue; }
    const pcl::PointXYZ& src = (*cloud)[idx];
    pts[idx].x += static_cast<double>(q.x) - static_cast<double>(src.x);
    pts[idx].y += static_cast<double>(q.y) - static_cast<double>(src.y);
    pts[idx].z += static_cast<double>(q.z) - static_cast<double>(src.z);
    done[idx] = 1;
    ++moved;
  }
  std::cerr << "mls: mean_nn_spacing=" << spacing << " radius=" << radius << " projected=" << moved
            << " kept_original=" << (pts.size() - moved);
  if (duplicate) std::cerr << " ignored_duplicates=" << duplicate;
  std::cerr << "\n";
}

// --------------------------------------------------------------------------
// CLI
// --------------------------------------------------------------------------

const char* kUsage =
    "usage: classical_smooth METHOD IN.ply OUT.ply [options]\n"
    "methods:\n"
    "  jet        --k 30 --passes 1                  CGAL jet_smooth_point_set\n"
    "  bilateral  --k 30 --sharpness 25 --passes 3   CGAL jet normals + bilateral_smooth_point_set\n"
    "             [--orient 0|1]                    1: orient the normals (mst_orient_normals) first; default 0\n"
    "  mls        --radius-mult 5                    PCL MovingLeastSquares (order 2, radius = mult x mean NN spacing)\n"
    "common options:\n"
    "  --threads N   worker threads (0 = all cores, default)\n"
    "Output: binary little-endian PLY, float64 x y z, same points in the same order.\n"
    "Prints elapsed_s=<seconds of smoothing> to stderr.\n";

struct UsageError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

double parse_num(const std::string& flag, const char* s) {
  char* end = nullptr;
  errno = 0;
  const double v = std::strtod(s, &end);
  if (end == s || *end != '\0' || errno != 0 || !std::isfinite(v))
    throw UsageError("option " + flag + " needs a number, got '" + s + "'");
  return v;
}

long parse_int(const std::string& flag, const char* s, long lo, long hi) {
  const double v = parse_num(flag, s);
  if (v != std::floor(v) || v < lo || v > hi)
    throw UsageError("option " + flag + " needs an integer in [" + std::to_string(lo) + ", " + std::to_string(hi) +
                     "], got '" + s + "'");
  return static_cast<long>(v);
}

}  // namespace

int main(int argc, char** argv) {
  try {
    if (argc >= 2 && (std::string(argv[1]) == "-h" || std::string(argv[1]) == "--help")) {
      std::cout << kUsage;
      return 0;
    }
    if (argc < 4) throw UsageError("expected METHOD IN.ply OUT.ply");
    const std::string method = argv[1], in_path = argv[2], out_path = argv[3];
    if (method != "jet" && method != "bilateral" && method != "mls")
      throw UsageError("unknown method '" + method + "' (expected jet, bilateral or mls)");
    Options o;
    for (int i = 4; i < argc; ++i) {
      const std::string f = argv[i];
      if (i + 1 >= argc) throw UsageError("option " + f + " needs a value");
      const char* v = argv[++i];
      if (f == "--k" && method != "mls") o.k = static_cast<unsigned>(parse_int(f, v, 2, 100000));
      else if (f == "--passes" && method != "mls") o.passes = static_cast<int>(parse_int(f, v, 1, 1000));
      else if (f == "--sharpness" && method == "bilateral") {
        o.sharpness = parse_num(f, v);
        if (!(o.sharpness > 0 && o.sharpness < 90)) throw UsageError("--sharpness must be in (0, 90) degrees");
      } else if (f == "--orient" && method == "bilateral") {
        o.orient = parse_int(f, v, 0, 1) == 1;
      } else if (f == "--radius-mult" && method == "mls") {
        o.radius_mult = parse_num(f, v);
        if (!(o.radius_mult > 0)) throw UsageError("--radius-mult must be > 0");
      } else if (f == "--threads") o.threads = static_cast<unsigned>(parse_int(f, v, 0, 4096));
      else throw UsageError("unknown option '" + f + "' for method " + method);
    }
    if (o.passes < 0) o.passes = method == "bilateral" ? 3 : 1;
    if (o.threads == 0) o.threads = std::max(1u, std::thread::hardware_concurrency());

#ifdef CGAL_LINKED_WITH_TBB
    tbb::global_control tbb_limit(tbb::global_control::max_allowed_parallelism, o.threads);
#endif

    std::vector<Xyz> pts = read_ply(in_path);
    const std::size_t n_in = pts.size();
    if (method != "mls" && n_in <= o.k)
      throw std::runtime_error("cloud has " + std::to_string(n_in) + " points; --k " + std::to_string(o.k) +
                               " needs more than k points");
    if (method == "mls" && n_in < 3) throw std::runtime_error("mls needs at least 3 points");

    const auto t0 = std::chrono::steady_clock::now();
    std::size_t unoriented = 0;
    if (method == "jet") smooth_jet(pts, o);
    else if (method == "bilateral") smooth_bilateral(pts, o, unoriented);
    else smooth_mls(pts, o);
    const auto t1 = std::chrono::steady_clock::now();

    if (pts.size() != n_in) throw std::logic_error("point count changed");  // cannot happen: all methods are in place
    for (std::size_t i = 0; i < pts.size(); ++i)
      if (!std::isfinite(pts[i].x) || !std::isfinite(pts[i].y) || !std::isfinite(pts[i].z))
        throw std::runtime_error(method + " produced a non-finite coordinate at point " + std::to_string(i));
    write_ply(out_path, pts);

    const double secs = std::chrono::duration<double>(t1 - t0).count();
    std::cerr << method << ": points=" << n_in << " threads=" << o.threads << " concurrency="
              << (method == "mls" ? "OpenMP (PCL)" : kConcurrency);
    if (method == "bilateral")
      std::cerr << " normals=" << (o.orient ? "mst-oriented unoriented_left=" + std::to_string(unoriented) : "unoriented");
    std::cerr << "\n";
    std::cerr << "elapsed_s=" << secs << "\n";
    return 0;
  } catch (const UsageError& e) {
    std::cerr << "classical_smooth: " << e.what() << "\n\n" << kUsage;
    return 2;
  } catch (const std::exception& e) {
    std::cerr << "classical_smooth: error: " << e.what() << "\n";
    return 1;
  }
}
