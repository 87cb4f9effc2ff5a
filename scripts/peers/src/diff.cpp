// peer_diff: checks that a smoothed PLY keeps its input's points one for one.
//
//   peer_diff IN.ply OUT.ply
//
// Fails (exit 1) unless both have the same number of points and, when IN has scan_index,
// OUT has the same scan_index sequence. Prints the per-point displacement |out_i - in_i|
// (mean, rms, max over the points finite in both): small values (about the noise) mean the
// order is kept; a shuffled order would give about the object's size. One line to stdout:
//   points N mean M rms R max X
#include "common.hpp"

int main(int argc, char** argv) {
    if (argc != 3) {
        std::fprintf(stderr, "usage: peer_diff IN.ply OUT.ply\n");
        return 2;
    }
    try {
        const peers::Cloud a = peers::read_ply(argv[1]);
        const peers::Cloud b = peers::read_ply(argv[2]);
        if (a.n != b.n)
            throw std::runtime_error(std::string(argv[2]) + ": " + std::to_string(b.n) +
                                     " points, the input has " + std::to_string(a.n));
        if (a.has_scan && (!b.has_scan || a.scan != b.scan))
            throw std::runtime_error(std::string(argv[2]) + ": scan_index missing or not the input's");
        double sum = 0, sq = 0, mx = 0;
        std::size_t m = 0;
        for (std::size_t i = 0; i < a.n; ++i) {
            const double* p = &a.xyz[3 * i];
            const double* q = &b.xyz[3 * i];
            if (!peers::finite3(p) || !peers::finite3(q)) continue;
            const double d = std::sqrt((p[0] - q[0]) * (p[0] - q[0]) + (p[1] - q[1]) * (p[1] - q[1]) +
                                       (p[2] - q[2]) * (p[2] - q[2]));
            sum += d;
            sq += d * d;
            mx = std::max(mx, d);
            ++m;
        }
        std::printf("points %zu mean %.6g rms %.6g max %.6g\n", a.n, m ? sum / m : 0.0,
                    m ? std::sqrt(sq / m) : 0.0, mx);
        return 0;
    } catch (const std::exception& e) {
        std::fprintf(stderr, "peer_diff: error: %s\n", e.what());
        return 1;
    }
}
