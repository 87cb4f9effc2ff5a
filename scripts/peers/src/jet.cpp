// peer_jet: CGAL jet smoothing (CGAL::jet_smooth_point_set) of a PLY point cloud, as a
// peer to compare beltrami with.
//
//   peer_jet IN.ply OUT.ply [--threads N]
//
// Each point is projected onto a degree-2 jet (polynomial height function, CGAL's defaults:
// degree_fitting 2, degree_monge 2) fitted to its k = 24 nearest neighbours. Runs with
// CGAL::Parallel_tag (TBB), limited to N threads (default 2). Writes x y z (double) in the
// input's point order, plus scan_index when the input has it. Prints `seconds: X`, the
// wall time of the smoothing call, to stderr.
#define CGAL_LINKED_WITH_TBB 1
#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/jet_smooth_point_set.h>
#include <tbb/global_control.h>

#include "common.hpp"

using Kernel = CGAL::Exact_predicates_inexact_constructions_kernel;
using Point = Kernel::Point_3;

int main(int argc, char** argv) {
    const unsigned k = 24;
    const peers::Args args =
        peers::parse_args(argc, argv, "usage: peer_jet IN.ply OUT.ply [--threads N]");
    try {
        const peers::Cloud cloud = peers::read_ply(args.in);
        const std::vector<std::size_t> idx = peers::finite_points(cloud, "peer_jet");
        if (idx.size() <= k)
            throw std::runtime_error(args.in + ": " + std::to_string(idx.size()) +
                                     " finite points; jet smoothing needs more than k = 24");
        std::vector<Point> pts;
        pts.reserve(idx.size());
        for (std::size_t i : idx)
            pts.emplace_back(cloud.xyz[3 * i], cloud.xyz[3 * i + 1], cloud.xyz[3 * i + 2]);

        tbb::global_control limit(tbb::global_control::max_allowed_parallelism, args.threads);
        const double t0 = peers::now_seconds();
        CGAL::jet_smooth_point_set<CGAL::Parallel_tag>(pts, k);  // keeps the order
        const double t1 = peers::now_seconds();

        std::vector<double> out = cloud.xyz;
        std::size_t bad = 0;
        for (std::size_t j = 0; j < idx.size(); ++j) {
            const double p[3] = {pts[j].x(), pts[j].y(), pts[j].z()};
            if (!peers::finite3(p)) { ++bad; continue; }  // keep the input point
            for (int d = 0; d < 3; ++d) out[3 * idx[j] + d] = p[d];
        }
        if (bad)
            std::fprintf(stderr, "peer_jet: %zu points came out non-finite; kept their input position\n", bad);
        peers::write_ply(args.out, cloud, out, "CGAL jet_smooth_point_set k=24 degree 2");
        std::fprintf(stderr, "peer_jet: %zu points, k = %u, %d threads\n", cloud.n, k, args.threads);
        std::fprintf(stderr, "seconds: %.3f\n", t1 - t0);
        return 0;
    } catch (const std::exception& e) {
        std::fprintf(stderr, "peer_jet: error: %s\n", e.what());
        return 1;
    }
}
