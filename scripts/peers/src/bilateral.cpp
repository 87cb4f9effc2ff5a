// peer_bilateral: CGAL bilateral (edge-aware) smoothing (CGAL::bilateral_smooth_point_set)
// of a PLY point cloud, as a peer to compare beltrami with.
//
//   peer_bilateral IN.ply OUT.ply [--threads N]
//
// Normals are always estimated here, whatever the input carries: CGAL::jet_estimate_normals
// with k = 24, oriented by CGAL::mst_orient_normals with k = 24 (points the MST cannot
// reach keep their unoriented normal; their count is printed). Then 3 iterations of
// bilateral_smooth_point_set with k = 30 and sharpness angle 25 degrees (each iteration
// updates points and normals). Normal estimation and smoothing run with
// CGAL::Parallel_tag (TBB), limited to N threads (default 2); the MST orientation is
// sequential in CGAL. Writes x y z (double) in the input's point order, plus scan_index
// when the input has it. Prints to stderr the wall time of each stage and `seconds: X`,
// their sum (normals + orientation + smoothing).
#define CGAL_LINKED_WITH_TBB 1
#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/bilateral_smooth_point_set.h>
#include <CGAL/jet_estimate_normals.h>
#include <CGAL/mst_orient_normals.h>
#include <CGAL/property_map.h>
#include <tbb/global_control.h>

#include <tuple>

#include "common.hpp"

using Kernel = CGAL::Exact_predicates_inexact_constructions_kernel;
using Point = Kernel::Point_3;
using Vector = Kernel::Vector_3;
using PNI = std::tuple<Point, Vector, std::size_t>;  // point, normal, input index
using PointMap = CGAL::Nth_of_tuple_property_map<0, PNI>;
using NormalMap = CGAL::Nth_of_tuple_property_map<1, PNI>;

int main(int argc, char** argv) {
    const unsigned k_normals = 24, k_smooth = 30, iterations = 3;
    const double sharpness_deg = 25.0;
    const peers::Args args =
        peers::parse_args(argc, argv, "usage: peer_bilateral IN.ply OUT.ply [--threads N]");
    try {
        const peers::Cloud cloud = peers::read_ply(args.in);
        const std::vector<std::size_t> idx = peers::finite_points(cloud, "peer_bilateral");
        if (idx.size() <= k_smooth)
            throw std::runtime_error(args.in + ": " + std::to_string(idx.size()) +
                                     " finite points; bilateral smoothing needs more than k = 30");
        std::vector<PNI> pts;
        pts.reserve(idx.size());
        for (std::size_t i : idx)
            pts.emplace_back(Point(cloud.xyz[3 * i], cloud.xyz[3 * i + 1], cloud.xyz[3 * i + 2]),
                             Vector(0, 0, 0), i);
        const auto np = CGAL::parameters::point_map(PointMap()).normal_map(NormalMap());

        tbb::global_control limit(tbb::global_control::max_allowed_parallelism, args.threads);
        const double t0 = peers::now_seconds();
        CGAL::jet_estimate_normals<CGAL::Parallel_tag>(pts, k_normals, np);
        const double t1 = peers::now_seconds();
        // mst_orient_normals reorders the range (unoriented points last); the stored input
        // index puts every point back in its place below.
        const auto unoriented = CGAL::mst_orient_normals(pts, k_normals, np);
        const std::size_t n_unoriented = static_cast<std::size_t>(pts.end() - unoriented);
        const double t2 = peers::now_seconds();
        for (unsigned it = 0; it < iterations; ++it)
            CGAL::bilateral_smooth_point_set<CGAL::Parallel_tag>(
                pts, k_smooth, np.sharpness_angle(sharpness_deg));
        const double t3 = peers::now_seconds();

        std::vector<double> out = cloud.xyz;
        std::size_t bad = 0;
        for (const PNI& q : pts) {
            const Point& p = std::get<0>(q);
            const double v[3] = {p.x(), p.y(), p.z()};
            if (!peers::finite3(v)) { ++bad; continue; }  // keep the input point
            for (int d = 0; d < 3; ++d) out[3 * std::get<2>(q) + d] = v[d];
        }
        if (n_unoriented)
            std::fprintf(stderr, "peer_bilateral: %zu points left unoriented by the MST (normal kept as estimated)\n",
                         n_unoriented);
        if (bad)
            std::fprintf(stderr, "peer_bilateral: %zu points came out non-finite; kept their input position\n", bad);
        peers::write_ply(args.out, cloud, out,
                         "CGAL bilateral_smooth_point_set k=30 sharpness 25 deg, 3 iterations; "
                         "jet normals k=24, MST orientation k=24");
        std::fprintf(stderr, "peer_bilateral: %zu points, %d threads\n", cloud.n, args.threads);
        std::fprintf(stderr, "normals_seconds: %.3f\norient_seconds: %.3f\nsmooth_seconds: %.3f\n",
                     t1 - t0, t2 - t1, t3 - t2);
        std::fprintf(stderr, "seconds: %.3f\n", t3 - t0);
        return 0;
    } catch (const std::exception& e) {
        std::fprintf(stderr, "peer_bilateral: error: %s\n", e.what());
        return 1;
    }
}
