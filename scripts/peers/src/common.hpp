// Shared by the peer smoothers (jet.cpp, bilateral.cpp, mls.cpp): a small PLY reader and
// writer, the command line, thread count and timing.
//
// Reads the `vertex` element of any PLY that beltrami reads or writes: ascii,
// binary_little_endian or binary_big_endian; scalar properties of any PLY type (x, y, z
// float or double; extra properties such as nx ny nz, scan_index, confidence are
// skipped or kept as below); list properties and other elements (faces, range_grid) are
// skipped. Keeps x y z (as double), nx ny nz when present and scan_index when present.
//
// Writes binary_little_endian: x y z as double, in the input's point order, then
// scan_index with the input's type when the input had one.
//
// Errors are thrown as std::runtime_error naming the file; main() catches them, prints
// them and exits 1.
#pragma once

#include <algorithm>
#include <cctype>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace peers {

struct Cloud {
    std::size_t n = 0;
    std::vector<double> xyz;      // 3n
    bool has_normals = false;
    std::vector<double> normals;  // 3n when has_normals
    bool has_scan = false;
    std::string scan_type;        // the PLY type name of scan_index, as in the input
    std::vector<double> scan;     // n when has_scan (exact for every integer PLY type)
};

struct Prop {
    std::string name, type;        // scalar type, or the item type of a list
    bool list = false;
    std::string count_type;        // list only
};

struct Element {
    std::string name;
    std::size_t count = 0;
    std::vector<Prop> props;
};

inline int type_size(const std::string& t) {
    if (t == "char" || t == "uchar" || t == "int8" || t == "uint8") return 1;
    if (t == "short" || t == "ushort" || t == "int16" || t == "uint16") return 2;
    if (t == "int" || t == "uint" || t == "int32" || t == "uint32" || t == "float" ||
        t == "float32")
        return 4;
    if (t == "double" || t == "float64") return 8;
    return 0;
}

// Decodes one binary value of PLY type t at p (file byte order; swap when big endian).
inline double decode(const unsigned char* p, const std::string& t, bool swap) {
    unsigned char b[8];
    const int s = type_size(t);
    for (int i = 0; i < s; ++i) b[i] = swap ? p[s - 1 - i] : p[i];
    if (t == "char" || t == "int8") { int8_t v; std::memcpy(&v, b, 1); return v; }
    if (t == "uchar" || t == "uint8") { uint8_t v; std::memcpy(&v, b, 1); return v; }
    if (t == "short" || t == "int16") { int16_t v; std::memcpy(&v, b, 2); return v; }
    if (t == "ushort" || t == "uint16") { uint16_t v; std::memcpy(&v, b, 2); return v; }
    if (t == "int" || t == "int32") { int32_t v; std::memcpy(&v, b, 4); return v; }
    if (t == "uint" || t == "uint32") { uint32_t v; std::memcpy(&v, b, 4); return v; }
    if (t == "float" || t == "float32") { float v; std::memcpy(&v, b, 4); return v; }
    double v; std::memcpy(&v, b, 8); return v;
}

inline bool host_is_little_endian() {
    const uint16_t one = 1;
    unsigned char c;
    std::memcpy(&c, &one, 1);
    return c == 1;
}

inline Cloud read_ply(const std::string& path) {
    auto fail = [&](const std::string& why) -> std::runtime_error {
        return std::runtime_error(path + ": " + why);
    };
    std::ifstream in(path, std::ios::binary);
    if (!in) throw fail("cannot open for reading");

    std::string line;
    auto next_line = [&]() -> bool {
        if (!std::getline(in, line)) return false;
        if (!line.empty() && line.back() == '\r') line.pop_back();
        return true;
    };
    if (!next_line() || line != "ply") throw fail("not a PLY file (no 'ply' magic line)");

    std::string format;
    std::vector<Element> elements;
    bool ended = false;
    while (next_line()) {
        std::istringstream ls(line);
        std::string kw;
        ls >> kw;
        if (kw.empty() || kw == "comment" || kw == "obj_info") continue;
        if (kw == "format") {
            ls >> format;
        } else if (kw == "element") {
            Element e;
            long long count = -1;
            ls >> e.name >> count;
            if (e.name.empty() || count < 0) throw fail("bad header line '" + line + "'");
            e.count = static_cast<std::size_t>(count);
            elements.push_back(e);
        } else if (kw == "property") {
            if (elements.empty()) throw fail("property before any element: '" + line + "'");
            Prop p;
            std::string t;
            ls >> t;
            if (t == "list") {
                p.list = true;
                ls >> p.count_type >> p.type >> p.name;
                if (type_size(p.count_type) == 0 || p.count_type == "float" ||
                    p.count_type == "double" || p.count_type == "float32" ||
                    p.count_type == "float64")
                    throw fail("bad list count type in '" + line + "'");
            } else {
                p.type = t;
                ls >> p.name;
            }
            if (type_size(p.type) == 0 || p.name.empty())
                throw fail("unknown property type in '" + line + "'");
            elements.back().props.push_back(p);
        } else if (kw == "end_header") {
            ended = true;
            break;
        } else {
            throw fail("unknown header line '" + line + "'");
        }
    }
    if (!ended) throw fail("header has no end_header line");
    const bool ascii = format == "ascii";
    const bool big = format == "binary_big_endian";
    if (!ascii && !big && format != "binary_little_endian")
        throw fail("unsupported format '" + format + "'");
    const bool swap = big == host_is_little_endian();

    // The rest of the file, in memory.
    std::vector<unsigned char> body((std::istreambuf_iterator<char>(in)),
                                    std::istreambuf_iterator<char>());
    body.push_back(0);  // a terminator for strtod in ascii mode
    const unsigned char* cur = body.data();
    const unsigned char* end = body.data() + body.size() - 1;

    // Reads the next value (ascii token or binary scalar of type t).
    auto next_value = [&](const std::string& t, const std::string& what) -> double {
        if (ascii) {
            while (cur < end && std::isspace(*cur)) ++cur;
            if (cur >= end) throw fail("file ends early, in " + what);
            char* after = nullptr;
            const double v = std::strtod(reinterpret_cast<const char*>(cur), &after);
            if (reinterpret_cast<const unsigned char*>(after) == cur)
                throw fail("not a number in " + what);
            cur = reinterpret_cast<const unsigned char*>(after);
            return v;
        }
        const int s = type_size(t);
        if (end - cur < s) throw fail("file ends early, in " + what);
        const double v = decode(cur, t, swap);
        cur += s;
        return v;
    };

    Cloud c;
    bool found = false;
    for (const Element& e : elements) {
        const bool is_vertex = e.name == "vertex";
        if (is_vertex && found) throw fail("two vertex elements");
        int ix = -1, iy = -1, iz = -1, inx = -1, iny = -1, inz = -1, is = -1;
        std::size_t min_record = 0;
        for (std::size_t k = 0; k < e.props.size(); ++k) {
            const Prop& p = e.props[k];
            min_record += p.list ? type_size(p.count_type) : type_size(p.type);
            if (!is_vertex || p.list) continue;
            const int ki = static_cast<int>(k);
            if (p.name == "x") ix = ki;
            if (p.name == "y") iy = ki;
            if (p.name == "z") iz = ki;
            if (p.name == "nx") inx = ki;
            if (p.name == "ny") iny = ki;
            if (p.name == "nz") inz = ki;
            if (p.name == "scan_index") is = ki;
        }
        // A count the file cannot hold means a bad header, not a huge allocation.
        const std::size_t per = ascii ? 2 : std::max<std::size_t>(min_record, 1);
        if (e.count > 0 && static_cast<std::size_t>(end - cur) / per < e.count)
            throw fail("header says " + std::to_string(e.count) + " " + e.name +
                       " records, more than the file holds");
        if (is_vertex) {
            if (ix < 0 || iy < 0 || iz < 0) throw fail("vertex element has no x, y, z");
            found = true;
            c.n = e.count;
            c.xyz.resize(3 * c.n);
            c.has_normals = inx >= 0 && iny >= 0 && inz >= 0;
            if (c.has_normals) c.normals.resize(3 * c.n);
            c.has_scan = is >= 0;
            if (c.has_scan) {
                c.scan_type = e.props[is].type;
                c.scan.resize(c.n);
            }
        }
        std::vector<double> rec(e.props.size());
        for (std::size_t i = 0; i < e.count; ++i) {
            for (std::size_t k = 0; k < e.props.size(); ++k) {
                const Prop& p = e.props[k];
                if (p.list) {
                    const double m = next_value(p.count_type, e.name + " " + std::to_string(i));
                    if (m < 0 || m > 1e9) throw fail("bad list length in " + e.name);
                    for (long j = 0; j < static_cast<long>(m); ++j)
                        next_value(p.type, e.name + " " + std::to_string(i));
                } else {
                    rec[k] = next_value(p.type, e.name + " " + std::to_string(i));
                }
            }
            if (!is_vertex) continue;
            c.xyz[3 * i] = rec[ix];
            c.xyz[3 * i + 1] = rec[iy];
            c.xyz[3 * i + 2] = rec[iz];
            if (c.has_normals) {
                c.normals[3 * i] = rec[inx];
                c.normals[3 * i + 1] = rec[iny];
                c.normals[3 * i + 2] = rec[inz];
            }
            if (c.has_scan) c.scan[i] = rec[is];
        }
        if (is_vertex) break;  // nothing after the vertices is needed
    }
    if (!found) throw fail("no vertex element");
    if (c.n == 0) throw fail("no points");
    return c;
}

// Appends value v as PLY type t in little-endian byte order.
inline void encode(std::string& out, double v, const std::string& t) {
    unsigned char b[8];
    int s = type_size(t);
    if (t == "char" || t == "int8") { int8_t x = static_cast<int8_t>(v); std::memcpy(b, &x, 1); }
    else if (t == "uchar" || t == "uint8") { uint8_t x = static_cast<uint8_t>(v); std::memcpy(b, &x, 1); }
    else if (t == "short" || t == "int16") { int16_t x = static_cast<int16_t>(v); std::memcpy(b, &x, 2); }
    else if (t == "ushort" || t == "uint16") { uint16_t x = static_cast<uint16_t>(v); std::memcpy(b, &x, 2); }
    else if (t == "int" || t == "int32") { int32_t x = static_cast<int32_t>(v); std::memcpy(b, &x, 4); }
    else if (t == "uint" || t == "uint32") { uint32_t x = static_cast<uint32_t>(v); std::memcpy(b, &x, 4); }
    else if (t == "float" || t == "float32") { float x = static_cast<float>(v); std::memcpy(b, &x, 4); }
    else { std::memcpy(b, &v, 8); s = 8; }
    if (!host_is_little_endian()) std::reverse(b, b + s);
    out.append(reinterpret_cast<const char*>(b), s);
}

// Writes xyz (3n, the input's order) and, when the input had it, its scan_index.
inline void write_ply(const std::string& path, const Cloud& input, const std::vector<double>& xyz,
                      const std::string& comment) {
    std::string out;
    out += "ply\nformat binary_little_endian 1.0\ncomment " + comment + "\n";
    out += "element vertex " + std::to_string(input.n) + "\n";
    out += "property double x\nproperty double y\nproperty double z\n";
    if (input.has_scan) out += "property " + input.scan_type + " scan_index\n";
    out += "end_header\n";
    out.reserve(out.size() + input.n * (24 + 8));
    for (std::size_t i = 0; i < input.n; ++i) {
        for (int d = 0; d < 3; ++d) encode(out, xyz[3 * i + d], "double");
        if (input.has_scan) encode(out, input.scan[i], input.scan_type);
    }
    std::ofstream f(path, std::ios::binary | std::ios::trunc);
    if (!f) throw std::runtime_error(path + ": cannot open for writing");
    f.write(out.data(), static_cast<std::streamsize>(out.size()));
    f.close();
    if (!f) throw std::runtime_error(path + ": write failed");
}

inline bool finite3(const double* p) {
    return std::isfinite(p[0]) && std::isfinite(p[1]) && std::isfinite(p[2]);
}

// Indices of the points with finite coordinates (only these are smoothed; the others are
// copied through unchanged).
inline std::vector<std::size_t> finite_points(const Cloud& c, const char* prog) {
    std::vector<std::size_t> keep;
    keep.reserve(c.n);
    for (std::size_t i = 0; i < c.n; ++i)
        if (finite3(&c.xyz[3 * i])) keep.push_back(i);
    if (keep.size() < c.n)
        std::fprintf(stderr, "%s: %zu points with non-finite coordinates copied through unchanged\n",
                     prog, c.n - keep.size());
    return keep;
}

// Command line: PROG IN.ply OUT.ply [--threads N]
struct Args {
    std::string in, out;
    int threads = 2;
};

inline Args parse_args(int argc, char** argv, const char* usage) {
    Args a;
    std::vector<std::string> pos;
    for (int i = 1; i < argc; ++i) {
        std::string s = argv[i];
        if (s == "--threads" && i + 1 < argc) {
            a.threads = std::atoi(argv[++i]);
            if (a.threads < 1) a.threads = 1;
        } else if (s == "-h" || s == "--help") {
            std::fprintf(stdout, "%s\n", usage);
            std::exit(0);
        } else {
            pos.push_back(s);
        }
    }
    if (pos.size() != 2) {
        std::fprintf(stderr, "%s\n", usage);
        std::exit(2);
    }
    a.in = pos[0];
    a.out = pos[1];
    return a;
}

inline double now_seconds() {
    using namespace std::chrono;
    return duration<double>(steady_clock::now().time_since_epoch()).count();
}

}  // namespace peers
