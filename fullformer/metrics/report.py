"""Formatting the result of `fullformer evaluate` (:mod:`.evaluate`) as metrics.md: the paper's table layout
(MMD-CD x10^3, COV-CD %, JSD x10^2, 1-NNA-CD %), the paper's published rows beside it, the interior table."""
from __future__ import annotations


def _fmt(result: dict, key: str, scale: float, digits: int) -> str:
    v = result["metrics"].get(key)
    if v is None:
        return "n/a"
    s = f"{v * scale:.{digits}f}"
    std = (result.get("metrics_std") or {}).get(key)
    if result.get("seeds") and std is not None:
        s += f" ± {std * scale:.{digits}f}"
    return s


def format_report(result: dict) -> str:
    """metrics.md: the paper's table layout (MMD-CD x10^3, COV-CD %, JSD x10^2, 1-NNA-CD %)."""
    from .paper import PAPER_NOTE, paper_table

    m = result["metrics"]
    seeds = result.get("seeds")
    lines = ["# Generation metrics", "",
             f"Generated: `{result['generated']['source']}` ({result['n_generated']} clouds); reference: "
             f"`{result['reference']['source']}` ({result['n_reference']} clouds"
             f"{', split ' + result['split'] if result.get('split') else ''}); {result['n_points']} points per cloud.",
             f"Frame: **{result['frame']}** ({result['frame_description']}). CD: {result['cd_variant']}."
             + (f" EMD: {result['emd_variant']}." if result.get("emd_variant") else ""),
             (f"Mean ± std over {len(seeds)} generated subsets of {result['subset_size']} clouds (seeds {seeds})."
              if seeds else "All generated clouds used once (no --seeds)."), ""]
    head = ["", "MMD-CD (x10^3) ↓", "COV-CD (%) ↑", "JSD (x10^2) ↓", "1-NNA-CD (%)"]
    row = ["this run", _fmt(result, "MMD-CD", 1e3, 3), _fmt(result, "COV-CD", 100, 2), _fmt(result, "JSD", 100, 3),
           _fmt(result, "1-NNA-CD", 100, 2)]
    if "MMD-EMD" in m:
        head += ["MMD-EMD (x10^2) ↓", "COV-EMD (%) ↑", "1-NNA-EMD (%)"]
        row += [_fmt(result, "MMD-EMD", 1e2, 3), _fmt(result, "COV-EMD", 100, 2), _fmt(result, "1-NNA-EMD", 100, 2)]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head), "| " + " | ".join(row) + " |"]
    for p in paper_table():
        prow = [f"paper: FullFormer, {p['dataset']}", f"{p['MMD-CD x1e3']:.2f}", f"{p['COV-CD %']:.2f}",
                f"{p['JSD (paper scale)']:.2f} (paper scale)", "–"]
        prow += ["–"] * (len(head) - len(prow))
        lines.append("| " + " | ".join(prow) + " |")
    lines += ["", f"1-NNA per-set accuracies: generated {_fmt(result, '1-NNA-CD-acc-generated', 100, 2)} %, "
                  f"reference {_fmt(result, '1-NNA-CD-acc-reference', 100, 2)} % (50 % is ideal).", ""]
    if "MMD-CD-interior" in m:
        lines += ["## Interior", "",
                  "| MMD-CD-interior (x10^3) ↓ | COV-CD-interior (%) ↑ | interior fraction generated | "
                  "interior fraction reference | clouds with interior (gen / ref) |", "|---|---|---|---|---|",
                  f"| {_fmt(result, 'MMD-CD-interior', 1e3, 3)} | {_fmt(result, 'COV-CD-interior', 100, 2)} | "
                  f"{_fmt(result, 'interior_fraction_generated', 1, 3)} | "
                  f"{_fmt(result, 'interior_fraction_reference', 1, 3)} | "
                  f"{m.get('n_generated_with_interior')} / {m.get('n_reference_with_interior')} |", "",
                  f"Method: {result['interior_method']}.", ""]
    lines += [f"Note: {PAPER_NOTE}", "", "Raw, unscaled values are in metrics.json.", ""]
    return "\n".join(lines)
