#!/usr/bin/env python3
"""Writes the generated part of the fuzz seed corpus (run from the repository root:
`python3 fuzz/make_seeds.py`). Deterministic: re-running reproduces the files byte for byte.

fuzz/corpus/ply/    PLY files: ascii, binary_little_endian and binary_big_endian, every scalar
                    type under its canonical name and its alias, list properties (vertex lists,
                    faces, range_grid), comments and obj_info, plus near-valid files (truncated,
                    wrong counts, huge counts, huge or negative list lengths, broken headers).
                    The small files of tests/fixtures/ply are copied in as well.
fuzz/corpus/config/ The configs of configs/ and tests/fixtures/configs/invalid, and a few more.
fuzz/corpus/conf/   data/bunny/bun.conf and variants.
"""
import os
import shutil
import struct

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "fuzz", "corpus")

FMT = {  # PLY type -> struct code
    "char": "b", "uchar": "B", "short": "h", "ushort": "H",
    "int": "i", "uint": "I", "float": "f", "double": "d",
}
ALIAS = {
    "char": "int8", "uchar": "uint8", "short": "int16", "ushort": "uint16",
    "int": "int32", "uint": "uint32", "float": "float32", "double": "float64",
}
SAMPLE = {  # a few values of each type, extremes included
    "char": [-128, 0, 127], "uchar": [0, 1, 255], "short": [-32768, 7, 32767],
    "ushort": [0, 300, 65535], "int": [-2147483648, -1, 2147483647],
    "uint": [0, 4000000000, 4294967295], "float": [0.5, -1.25e-30, 3.0e38],
    "double": [0.1, -0.0, 1e300],
}
CANON = {a: c for c, a in ALIAS.items()}
ENC = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


def write(sub, name, data):
    path = os.path.join(OUT, sub, name)
    with open(path, "wb") as f:
        f.write(data.encode() if isinstance(data, str) else data)


def fmt(ty):
    return FMT[CANON.get(ty, ty)]


def text(v, ty):
    ty = CANON.get(ty, ty)
    if ty in ("float", "double"):
        return repr(float(v))
    return str(int(v))


def record(enc, props, values):
    """One record: props is [(kind, types...)], values one value (or list) per prop."""
    if enc == "ascii":
        toks = []
        for (kind, *tys), v in zip(props, values):
            if kind == "list":
                toks.append(str(len(v)))
                toks += [text(x, tys[1]) for x in v]
            else:
                toks.append(text(v, tys[0]))
        return (" ".join(toks) + "\n").encode()
    e = ENC[enc]
    out = b""
    for (kind, *tys), v in zip(props, values):
        if kind == "list":
            out += struct.pack(e + fmt(tys[0]), len(v))
            out += b"".join(struct.pack(e + fmt(tys[1]), x) for x in v)
        else:
            out += struct.pack(e + fmt(tys[0]), v)
    return out


def header(enc, elements, comments=()):
    h = "ply\nformat %s 1.0\n" % enc
    for c in comments:
        h += c + "\n"
    for name, count, props in elements:
        h += "element %s %d\n" % (name, count)
        for kind, *rest in props:
            if kind == "list":
                h += "property list %s %s %s\n" % tuple(rest)
            else:
                h += "property %s %s\n" % tuple(rest)
    return (h + "end_header\n").encode()


def ply(enc, elements, comments=()):
    """elements: [(name, [(kind, type(s)..., prop name)], [records])]"""
    decl = [(n, len(recs), props) for n, props, recs in elements]
    body = b""
    for _, props, recs in elements:
        stripped = [(p[0], *p[1:-1]) for p in props]
        body += b"".join(record(enc, stripped, r) for r in recs)
    return header(enc, decl, comments) + body


def xyz(ty):
    return [("s", ty, "x"), ("s", ty, "y"), ("s", ty, "z")]


def main():
    for sub in ("ply", "config", "conf"):
        os.makedirs(os.path.join(OUT, sub), exist_ok=True)

    # --- PLY: every scalar type in every encoding, canonical names and aliases -----------
    for enc in ENC:
        short = {"ascii": "ascii", "binary_little_endian": "le", "binary_big_endian": "be"}[enc]
        for names in ("canonical", "alias"):
            rename = (lambda t: t) if names == "canonical" else (lambda t: ALIAS[t])
            for pos in ("float", "double"):
                props = [("s", rename(pos), a) for a in "xyz"]
                props += [("s", rename(t), "p_" + t) for t in FMT]
                recs = []
                for i in range(3):
                    vals = [SAMPLE[pos][i], -SAMPLE[pos][(i + 1) % 3], float(i)]
                    vals += [SAMPLE[t][i] for t in FMT]
                    recs.append(vals)
                data = ply(enc, [("vertex", props, recs)])
                write("ply", "types_%s_%s_%s.ply" % (short, names, pos), data)
        # Lists: a vertex list property (dropped), faces with every index type, range_grid.
        for count_ty, item_ty in (("uchar", "int"), ("uint8", "uint32"), ("ushort", "short"),
                                  ("int", "uint"), ("char", "uchar"), ("uint", "int")):
            vprops = xyz("float") + [("list", count_ty, "double", "samples"),
                                     ("s", "uchar", "red")]
            vrecs = [[0.0, 0.0, 0.0, [1.5, 2.5], 10], [1.0, 0.0, 0.0, [], 20],
                     [1.0, 1.0, 0.0, [0.25], 30], [0.0, 1.0, 0.5, [1.0, 2.0, 3.0], 40]]
            fprops = [("list", count_ty, item_ty, "vertex_indices"), ("s", "uchar", "flags")]
            frecs = [[[0, 1, 2], 1], [[0, 1, 2, 3], 2], [[3, 2], 3]]
            gprops = [("list", count_ty, item_ty, "vertex_indices")]
            grecs = [[[0]], [[]], [[1, 2]]]
            data = ply(enc, [("vertex", vprops, vrecs), ("face", fprops, frecs),
                             ("range_grid", gprops, grecs)],
                       comments=("comment seed", "obj_info num_cols 3"))
            write("ply", "lists_%s_%s_%s.ply" % (short, count_ty, item_ty), data)
        # vertex_index instead of vertex_indices, faces before vertices.
        data = ply(enc, [("face", [("list", "uchar", "int", "vertex_index")], [[[0, 1, 2]]]),
                         ("vertex", xyz("double"), [[0, 0, 0], [1, 0, 0], [0, 1, 0]])])
        write("ply", "faces_first_%s.ply" % short, data)
        # Empty vertex element, and an element without properties.
        write("ply", "empty_%s.ply" % short,
              ply(enc, [("vertex", xyz("float"), []), ("nothing", [], [])]))

        # --- near-valid PLY ---------------------------------------------------------------
        good = ply(enc, [("vertex", xyz("float") + [("s", "ushort", "q")],
                          [[0.0, 1.0, 2.0, 5], [3.0, 4.0, 5.0, 6]]),
                         ("face", [("list", "uchar", "int", "vertex_indices")], [[[0, 1, 0]]])])
        write("ply", "good_%s.ply" % short, good)
        write("ply", "truncated_%s.ply" % short, good[:-3])
        write("ply", "trailing_%s.ply" % short, good + b"\x00junk\n")
        for count, tag in ((10 ** 12, "huge_count"), (2 ** 32 - 1, "u32max_count"),
                           (3, "short_count")):
            props = xyz("float")
            data = header(enc, [("vertex", count, [(p[0], p[1], p[2]) for p in props])])
            data += record(enc, [("s", "float")] * 3, [1.0, 2.0, 3.0]) * 2
            write("ply", "%s_%s.ply" % (tag, short), data)
        # A uint list claiming 4e9 entries, with three present.
        hdr = header(enc, [("vertex", 3, [("s", "float", a) for a in "xyz"]),
                           ("face", 1, [("list", "uint", "int", "vertex_indices")])])
        verts = b"".join(record(enc, [("s", "float")] * 3, v)
                         for v in ([0, 0, 0], [1, 0, 0], [0, 1, 0]))
        if enc == "ascii":
            face = b"4000000000 0 1 2\n"
        else:
            face = struct.pack(ENC[enc] + "Iiii", 4000000000, 0, 1, 2)
        write("ply", "list_4e9_%s.ply" % short, hdr + verts + face)
        # A negative int list length.
        hdr = header(enc, [("vertex", 3, [("s", "float", a) for a in "xyz"]),
                           ("face", 1, [("list", "int", "int", "vertex_indices")])])
        face = b"-3 0 1 2\n" if enc == "ascii" else struct.pack(ENC[enc] + "iiii", -3, 0, 1, 2)
        write("ply", "list_negative_%s.ply" % short, hdr + verts + face)

    # Broken headers (encoding-independent).
    broken = {
        "dup_property.ply": "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
                            "property float x\nproperty float y\nproperty float z\nend_header\n0 0 0 0\n",
        "no_format.ply": "ply\nelement vertex 1\nproperty float x\nproperty float y\n"
                         "property float z\nend_header\n0 0 0\n",
        "x_int.ply": "ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty int x\n"
                     "property float y\nproperty float z\nend_header\n\0\0\0\0\0\0\0\0\0\0\0\0",
        "crlf.ply": "ply\r\nformat ascii 1.0\r\nelement vertex 2\r\nproperty float x\r\n"
                    "property float y\r\nproperty float z\r\nend_header\r\n1 2 3\r\n4 5 6\r\n",
        "nan_inf.ply": "ply\nformat ascii 1.0\nelement vertex 3\nproperty double x\n"
                       "property double y\nproperty double z\nproperty float w\nend_header\n"
                       "nan inf -inf 1\n.5 5. +1e-3 -0\nNaN Infinity 1E300 3.4e38\n",
        "float_list_count.ply": "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
                                "property float y\nproperty float z\nelement face 1\n"
                                "property list float int vertex_indices\nend_header\n0 0 0\n1 0\n",
        "version_2.ply": "ply\nformat ascii 2.0\nelement vertex 0\nproperty float x\n"
                         "property float y\nproperty float z\nend_header\n",
    }
    for name, data in broken.items():
        write("ply", name, data)

    # The small test fixtures.
    fixtures = os.path.join(ROOT, "tests", "fixtures", "ply")
    for name in sorted(os.listdir(fixtures)):
        if name.endswith(".ply") or name.endswith(".bin"):
            shutil.copyfile(os.path.join(fixtures, name), os.path.join(OUT, "ply", "fixture_" + name))

    # --- configs ----------------------------------------------------------------------------
    for folder in (os.path.join(ROOT, "configs"),
                   os.path.join(ROOT, "tests", "fixtures", "configs", "invalid")):
        tag = "invalid_" if folder.endswith("invalid") else ""
        for name in sorted(os.listdir(folder)):
            if name.endswith(".yaml"):
                shutil.copyfile(os.path.join(folder, name),
                                os.path.join(OUT, "config", tag + name))
    extra = {
        "minimal.yaml": "version: 1\njobs:\n  - name: a\n    scans: [ { path: a.ply } ]\n"
                        "    output: { merged: out/a.ply }\n",
        "flow_style.yaml": "{version: 1, params: {noise_sigma: 0.01, grid: {size: 11, window: 5}},"
                           " jobs: [{name: a, scans: [{path: a.ply, translation: [1, 2, 3],"
                           " quaternion: [0, 0, 0, 1]}, {path: b.ply, matrix: [1,0,0,0, 0,1,0,0,"
                           " 0,0,1,0, 0,0,0,1]}], denoise: [0, b], output: {per_scan_dir: out,"
                           " ascii: true}}]}\n",
        "anchors.yaml": "version: 1\nparams: &p { noise_sigma: 0.02, flow: { iterations: 3 } }\n"
                        "jobs:\n  - name: a\n    params: *p\n    scans: &s [ { path: a.ply } ]\n"
                        "    output: { merged: a.ply.out }\n  - name: b\n    scans: *s\n"
                        "    params: { <<: *p, non_finite: drop }\n    output: { merged: b.out }\n",
        "stanford.yaml": "version: 1\njobs:\n  - name: bunny\n    stanford_conf: bun.conf\n"
                         "    denoise: all\n    output: { merged: out/bunny.ply }\n",
        "non_finite_values.yaml": "version: 1\nparams: { noise_sigma: .nan, flow: { dt: .inf } }\n"
                                  "jobs: []\n",
        "multi_doc.yaml": "version: 1\n---\nversion: 1\n...\n",
        "tags.yaml": "!!map { version: !!int 1, jobs: !!seq [] }\n",
        "empty.yaml": "",
    }
    for name, data in extra.items():
        write("config", name, data)

    # --- .conf ------------------------------------------------------------------------------
    shutil.copyfile(os.path.join(ROOT, "data", "bunny", "bun.conf"),
                    os.path.join(OUT, "conf", "bun.conf"))
    confs = {
        "comments.conf": "\ufeff# a comment\n\ncamera 0 0 0 0 0 0 1\r\n"
                         "  bmesh a.ply 1 2 3 0 0 0 1\r\nbmesh b.ply -1e-3 2.5E+2 0 0.5 0.5 0.5 0.5\n",
        "bad_number.conf": "bmesh a.ply 0 0 x 0 0 0 1\n",
        "zero_quaternion.conf": "bmesh a.ply 0 0 0 0 0 0 0\n",
        "short_line.conf": "bmesh a.ply 0 0 0 0 0 1\n",
        "unknown_keyword.conf": "mesh a.ply 0 0 0 0 0 0 1\n",
        "huge_numbers.conf": "bmesh a.ply 1e308 -1e308 0 1e300 1e300 0 1\n"
                             "bmesh b.ply 0 0 0 1e-300 0 0 1e-300\n",
        "inf.conf": "bmesh a.ply 0 0 0 0 0 0 inf\n",
    }
    for name, data in confs.items():
        write("conf", name, data)


if __name__ == "__main__":
    main()
