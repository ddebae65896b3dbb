"""A corpus of broken mesh files, shared by the loader, curation and preprocessing tests."""
from __future__ import annotations

from pathlib import Path

import numpy as np

GOOD_OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"


def write_corrupt_corpus(folder) -> dict[str, Path]:
    """Write one broken file per failure kind; returns {kind: path}. 'directory' is a folder named like a
    mesh file."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cases = {
        "truncated": GOOD_OBJ[: GOOD_OBJ.index("f 1 3 4") + 4],  # cut inside a face line
        "random_bytes": np.random.default_rng(0).integers(0, 256, 2048, dtype=np.uint8).tobytes(),
        "nan_vertex": GOOD_OBJ.replace("v 1 0 0", "v nan 0 0"),
        "index_out_of_range": GOOD_OBJ + "f 1 2 99\n",
        "empty": "",
        "zero_area": "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n",
    }
    out = {}
    for kind, content in cases.items():
        path = folder / kind / "model_normalized.obj"
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content)
        out[kind] = path
    directory = folder / "directory" / "model_normalized.obj"
    directory.mkdir(parents=True, exist_ok=True)
    out["directory"] = directory
    return out


# --- the fuzz corpus (issue 17): >= 150 bad or odd files, generated, never checked in ----------------------

BOX_OBJ = ("v -0.5 -0.5 -0.5\nv 0.5 -0.5 -0.5\nv 0.5 0.5 -0.5\nv -0.5 0.5 -0.5\n"
           "v -0.5 -0.5 0.5\nv 0.5 -0.5 0.5\nv 0.5 0.5 0.5\nv -0.5 0.5 0.5\n"
           "f 1 3 2\nf 1 4 3\nf 5 6 7\nf 5 7 8\nf 1 2 6\nf 1 6 5\nf 2 3 7\nf 2 7 6\nf 3 4 8\nf 3 8 7\nf 4 1 5\n"
           "f 4 5 8\n")


def _legal_rare_cases() -> dict[str, str]:
    """Legal OBJ files in rare syntax: each must be accepted by every stage."""
    lines = BOX_OBJ.splitlines()
    verts, faces = lines[:8], lines[8:]
    quads = ("f 1 4 3 2\nf 5 6 7 8\nf 1 2 6 5\nf 2 3 7 6\nf 3 4 8 7\nf 4 1 5 8\n")
    return {
        "legal_plain": BOX_OBJ,
        "legal_indented": "".join(f"  {line}\n" for line in lines),
        "legal_tab_indented": "".join(f"\t{line}\n" for line in lines),
        "legal_inline_comments": "".join(f"{line}  # item {i}\n" for i, line in enumerate(lines)),
        "legal_continuations": "".join(line.replace(" ", " \\\n", 1) + "\n" for line in lines),
        "legal_crlf": BOX_OBJ.replace("\n", "\r\n"),
        "legal_no_final_newline": BOX_OBJ.rstrip("\n"),
        "legal_blank_lines_and_comments": "# exported\n\n" + "\n\n".join(lines) + "\n# end\n",
        "legal_quads": "\n".join(verts) + "\n" + quads,
        "legal_negative_indices": "\n".join(verts) + "\n" + "".join(
            "f " + " ".join(str(int(i) - 9) for i in f.split()[1:]) + "\n" for f in faces),
        "legal_vt_vn": "\n".join(verts) + "\nvt 0 0\nvt 1 0\nvt 1 1\nvn 0 0 1\n" + "".join(
            "f " + " ".join(f"{i}/{k + 1}/1" for k, i in enumerate(f.split()[1:])) + "\n" for f in faces),
        "legal_v_slash_slash_vn": "\n".join(verts) + "\nvn 0 0 1\n" + "".join(
            "f " + " ".join(f"{i}//1" for i in f.split()[1:]) + "\n" for f in faces),
        "legal_groups_and_materials": "mtllib missing.mtl\no part_a\n" + "\n".join(verts) + "\nusemtl red\n"
                                      + "\n".join(faces[:6]) + "\ng part_b\ns 1\n" + "\n".join(faces[6:]) + "\n",
        "legal_interleaved_groups": "\n".join(verts[:4]) + "\n" + "f 1 4 3\nf 1 3 2\n" + "\n".join(verts[4:]) + "\n"
                                    + "\n".join(faces[2:]) + "\n",
        "legal_vertex_w_and_colors": "".join(f"{line} {'1.0' if i % 2 else '0.2 0.3 0.4'}\n"
                                             for i, line in enumerate(verts)) + "\n".join(faces) + "\n",
        "legal_exponents_and_signs": "".join(
            "v " + " ".join(f"{float(x):+.3e}" for x in line.split()[1:]) + "\n" for line in verts)
            + "\n".join(faces) + "\n",
        "legal_unreferenced_vertex": BOX_OBJ + "v 0.1 0.2 0.3\n",
        "legal_extra_spaces": "".join("  ".join(line.split()) + "   \n" for line in lines),
        "legal_millimetres": "".join("v " + " ".join(str(float(x) * 1000) for x in l.split()[1:]) + "\n"
                                     for l in verts) + "\n".join(faces) + "\n",
        "legal_micro_scale": "".join("v " + " ".join(repr(float(x) * 1e-6) for x in l.split()[1:]) + "\n"
                                     for l in verts) + "\n".join(faces) + "\n",
        "legal_duplicated_vertices": "".join(
            "".join(verts[int(i) - 1] + "\n" for i in f.split()[1:]) for f in faces)
            + "".join(f"f {3 * k + 1} {3 * k + 2} {3 * k + 3}\n" for k in range(len(faces))),
        "legal_line_elements": BOX_OBJ + "l 1 2\nl 2 3 4\n",
    }


def _bad_cases(rng) -> dict[str, bytes | str]:
    """Files every stage must refuse (each for a reason the loader names)."""
    lines = BOX_OBJ.splitlines()
    verts, faces = lines[:8], lines[8:]
    body = "\n".join(faces) + "\n"

    def with_vertex(token_line: str) -> str:
        return token_line + "\n" + "\n".join(verts[1:]) + "\n" + body

    cases: dict[str, bytes | str] = {
        "empty": "", "whitespace_only": "  \n\t\n\n", "comments_only": "# nothing\n# here\n",
        "vertices_only": "\n".join(verts) + "\n", "faces_only": body,
        "bare_f_at_end": BOX_OBJ + "f\n", "bare_f_no_newline": BOX_OBJ + "f", "bare_v": "v\n" + BOX_OBJ,
        "two_corner_face": BOX_OBJ + "f 1 2\n", "faces_before_vertices": body + "\n".join(verts) + "\n",
        "index_zero": BOX_OBJ + "f 0 1 2\n", "index_too_large": BOX_OBJ + "f 1 2 9\n",
        "negative_too_far": BOX_OBJ + "f -1 -2 -9\n", "index_non_numeric": BOX_OBJ + "f 1 2 x\n",
        "index_float": BOX_OBJ + "f 1 2 3.5\n", "vt_out_of_range": "\n".join(verts) + "\nvt 0 0\n"
        + "".join("f " + " ".join(f"{i}/{i}" for i in f.split()[1:]) + "\n" for f in faces),
        "vn_out_of_range": "\n".join(verts) + "\nvn 0 0 1\n"
        + "".join("f " + " ".join(f"{i}//2" for i in f.split()[1:]) + "\n" for f in faces),
        "vt_zero": "\n".join(verts) + "\nvt 0 0\n" + "".join(
            "f " + " ".join(f"{i}/0" for i in f.split()[1:]) + "\n" for f in faces),
        "vertex_two_numbers": with_vertex("v 0.5 0.5"), "vertex_text": with_vertex("v a b c"),
        "zero_area_line": "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n",
        "zero_area_point": "v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n",
        "random_bytes_with_nul": rng.integers(0, 256, 4096, dtype=np.uint8).tobytes(),
        "random_printable": bytes(rng.integers(33, 127, 3000, dtype=np.uint8)),
        "random_obj_keywords": "".join(rng.choice(["v ", "f ", "vt ", "# ", "g ", "x "]) + " ".join(
            str(int(k)) for k in rng.integers(-3, 12, rng.integers(0, 5))) + "\n" for _ in range(40)),
        "utf16_text": BOX_OBJ.encode("utf-16"),
        "gzip_bytes": b"\x1f\x8b\x08\x00" + bytes(rng.integers(0, 256, 500, dtype=np.uint8)),
        "png_bytes": b"\x89PNG\r\n\x1a\n" + bytes(rng.integers(0, 256, 500, dtype=np.uint8)),
        "ply_text_in_obj": "ply\nformat ascii 1.0\nelement vertex 3\nend_header\n0 0 0\n1 0 0\n0 1 0\n",
        "nul_after_header": BOX_OBJ[:40].encode() + b"\x00" * 64 + BOX_OBJ[40:].encode(),
    }
    for token in ("nan", "NaN", "inf", "-inf", "1e400", "-1e309"):
        cases[f"nonfinite_{token}"] = with_vertex(f"v {token} 0.5 0.5")
    for scale in (1e13, 1e30, 1e200, 1e300):
        cases[f"huge_{scale:.0e}"] = "".join(
            "v " + " ".join(repr(float(x) * scale) for x in l.split()[1:]) + "\n" for l in verts) + body
        cases[f"huge_outlier_{scale:.0e}"] = BOX_OBJ + f"v {scale!r} 0 0\n"
    for scale in (1e-13, 1e-30, 1e-200, 1e-320):
        cases[f"tiny_{scale:.0e}"] = "".join(
            "v " + " ".join(repr(float(x) * scale) for x in l.split()[1:]) + "\n" for l in verts) + body
    return cases


def write_fuzz_corpus(root, synset: str = "02958343", seed: int = 0, n_truncations: int = 70) -> list[dict]:
    """Write >= 150 odd model files into a ShapeNet-style folder ``root/<synset>/<id>/models/...``.

    Returns one dict per model: ``id`` (32 hex digits), ``kind``, ``path``, ``expect`` ("valid": legal OBJ
    every stage must accept, "invalid": every stage must refuse, or None: truncations at random bytes, which
    may or may not leave a complete mesh; every stage must then agree with the loader).
    Directories and named pipes stand where files should be.
    """
    import hashlib
    import os

    rng = np.random.default_rng(seed)
    root = Path(root)
    cases: list[tuple[str, object, str | None]] = []
    cases += [(k, v, "valid") for k, v in _legal_rare_cases().items()]
    cases += [(k, v, "invalid") for k, v in _bad_cases(rng).items()]
    sources = {"box": BOX_OBJ, "quads": _legal_rare_cases()["legal_quads"],
               "vt_vn": _legal_rare_cases()["legal_vt_vn"]}
    for i in range(n_truncations):  # truncations at random bytes (some end on a line boundary: still valid)
        name = list(sources)[i % len(sources)]
        data = sources[name].encode()
        cut = int(rng.integers(1, len(data)))
        cases.append((f"truncated_{i}_{name}_at_{cut}", data[:cut], None))
    for i in range(12):  # random single-byte corruptions of a valid file
        data = bytearray(BOX_OBJ.encode())
        pos = int(rng.integers(0, len(data)))
        data[pos] = int(rng.choice([ord(c) for c in "x-./ 0\n#"]))
        cases.append((f"flipped_{i}_at_{pos}_to_{data[pos]}", bytes(data), None))
    cases += [("directory", "dir", "invalid"), ("fifo", "fifo", "invalid")]

    out = []
    for kind, content, expect in cases:
        model_id = hashlib.md5(f"{seed}/{kind}".encode()).hexdigest()
        path = root / synset / model_id / "models" / "model_normalized.obj"
        path.parent.mkdir(parents=True, exist_ok=True)
        if content == "dir" and kind == "directory":
            path.mkdir()
        elif content == "fifo" and kind == "fifo":
            os.mkfifo(path)
        else:
            path.write_bytes(content if isinstance(content, bytes) else content.encode())
        out.append({"id": model_id, "kind": kind, "path": path, "expect": expect})
    return out
