// peer_mls: PCL moving least squares (pcl::MovingLeastSquares) smoothing of a PLY point
// cloud, as a peer to compare beltrami with.
//
//   peer_mls IN.ply OUT.ply [--threads N]
//
// Each point is projected onto a degree-2 polynomial fitted (PCL's Gaussian weights, its
// default SIMPLE projection) to the points within the search radius r, with no upsampling
// (one output point per input point). The radius follows one fixed rule, not tuned per data
// set:
//     r = 3 x s,   s = CGAL::compute_average_spacing(points, k = 6)
// (the mean over the points of the mean distance to their 6 nearest neighbours as CGAL
// 5.5 counts them, the point itself among them). Factor 3 puts about 30 points in the
// disc of a single uniform layer, the neighbourhood size of the CGAL peers (k = 24, 30).
// PCL works in float: coordinates are shifted to the bounding-box centre first and back
// after, in double. MLS runs on N OpenMP threads (setNumberOfThreads, default 2), the
// spacing on N TBB threads. PCL drops points it cannot fit (fewer than 3 neighbours in r);
// those keep their input position and are counted on stderr. Output order is the input's
// (PCL's own output order is per thread; getCorrespondingIndices maps it back). Writes
// x y z (double), plus scan_index when the input has it. Prints the stages' wall times and
// `seconds: X`, their sum (spacing + MLS).
#define CGAL_LINKED_WITH_TBB 1
#include <CGAL/Simple_cartesian.h>
#include <CGAL/compute_average_spacing.h>
#include <tbb/global_control.h>

#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl/search/kdtree.h>
#include <pcl/surface/mls.h>

#include "common.hpp"

using Point = CGAL::Simple_cartesian<double>::Point_3;

int main(int argc, char** argv) {
    const double factor = 3.0;
    const unsigned k_spacing = 6;
    const peers::Args args =
        peers::parse_args(argc, argv, "usage: peer_mls IN.ply OUT.ply [--threads N]");
    try {
        const peers::Cloud cloud = peers::read_ply(args.in);
        const std::vector<std::size_t> idx = peers::finite_points(cloud, "peer_mls");
        if (idx.size() <= k_spacing)
            throw std::runtime_error(args.in + ": " + std::to_string(idx.size()) +
                                     " finite points; MLS needs more than 6");
        double lo[3] = {HUGE_VAL, HUGE_VAL, HUGE_VAL}, hi[3] = {-HUGE_VAL, -HUGE_VAL, -HUGE_VAL};
        for (std::size_t i : idx)
            for (int d = 0; d < 3; ++d) {
                lo[d] = std::min(lo[d], cloud.xyz[3 * i + d]);
                hi[d] = std::max(hi[d], cloud.xyz[3 * i + d]);
            }
        const double c[3] = {(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2};
        std::vector<Point> pts;
        pts.reserve(idx.size());
        pcl::PointCloud<pcl::PointXYZ>::Ptr in(new pcl::PointCloud<pcl::PointXYZ>);
        in->reserve(idx.size());
        for (std::size_t i : idx) {
            const double* p = &cloud.xyz[3 * i];
            pts.emplace_back(p[0] - c[0], p[1] - c[1], p[2] - c[2]);
            in->push_back(pcl::PointXYZ(static_cast<float>(p[0] - c[0]), static_cast<float>(p[1] - c[1]),
                                        static_cast<float>(p[2] - c[2])));
        }

        tbb::global_control limit(tbb::global_control::max_allowed_parallelism, args.threads);
        const double t0 = peers::now_seconds();
        const double spacing = CGAL::compute_average_spacing<CGAL::Parallel_tag>(pts, k_spacing);
        const double radius = factor * spacing;
        const double t1 = peers::now_seconds();
        if (!(radius > 0) || !std::isfinite(radius))
            throw std::runtime_error(args.in + ": mean spacing is " + std::to_string(spacing) +
                                     " (all points coincide?)");

        pcl::MovingLeastSquares<pcl::PointXYZ, pcl::PointNormal> mls;
        mls.setInputCloud(in);
        mls.setSearchMethod(pcl::search::KdTree<pcl::PointXYZ>::Ptr(new pcl::search::KdTree<pcl::PointXYZ>));
        mls.setPolynomialOrder(2);
        mls.setSearchRadius(radius);
        mls.setComputeNormals(false);
        mls.setUpsamplingMethod(pcl::MovingLeastSquares<pcl::PointXYZ, pcl::PointNormal>::NONE);
        mls.setNumberOfThreads(args.threads);
        pcl::PointCloud<pcl::PointNormal> res;
        mls.process(res);
        const double t2 = peers::now_seconds();

        const pcl::PointIndicesPtr map = mls.getCorrespondingIndices();
        if (!map || map->indices.size() != res.size())
            throw std::runtime_error("PCL gave no usable corresponding indices");
        std::vector<double> out = cloud.xyz;
        std::vector<char> done(idx.size(), 0);
        std::size_t bad = 0;
        for (std::size_t j = 0; j < res.size(); ++j) {
            const int src = map->indices[j];
            if (src < 0 || static_cast<std::size_t>(src) >= idx.size() || done[src])
                throw std::runtime_error("PCL output point " + std::to_string(j) +
                                         " maps to no single input point");
            done[src] = 1;
            const double v[3] = {res[j].x + c[0], res[j].y + c[1], res[j].z + c[2]};
            if (!peers::finite3(v)) { ++bad; continue; }  // keep the input point
            for (int d = 0; d < 3; ++d) out[3 * idx[src] + d] = v[d];
        }
        const std::size_t dropped = idx.size() - res.size();
        if (dropped)
            std::fprintf(stderr, "peer_mls: PCL returned %zu of %zu points; the %zu dropped keep their input position\n",
                         res.size(), idx.size(), dropped);
        if (bad)
            std::fprintf(stderr, "peer_mls: %zu points came out non-finite; kept their input position\n", bad);
        peers::write_ply(args.out, cloud, out,
                         "PCL MovingLeastSquares order 2, radius 3 x CGAL average spacing (k=6), no upsampling");
        std::fprintf(stderr, "peer_mls: %zu points, mean spacing %.6g, radius %.6g, %d threads\n", cloud.n,
                     spacing, radius, args.threads);
        std::fprintf(stderr, "spacing_seconds: %.3f\nsmooth_seconds: %.3f\n", t1 - t0, t2 - t1);
        std::fprintf(stderr, "seconds: %.3f\n", t2 - t0);
        return 0;
    } catch (const std::exception& e) {
        std::fprintf(stderr, "peer_mls: error: %s\n", e.what());
        return 1;
    }
}
