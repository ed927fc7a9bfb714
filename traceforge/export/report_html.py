"""The report's figures (matplotlib, Agg, imported here only) and its self-contained HTML page: every
image is a ``data:`` URI, no script, nothing loaded from elsewhere."""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path

import numpy as np

DIST_TITLES = {
    "visible_frac": "visible fraction (raw.npz vis, per triplet)",
    "conf": "confidence (mean raw.npz conf over visible pairs)",
    "chunk_length_frames": "chunk length (source frames)",
    "arc_length_3d_m": "trace arc length, 3D triplets (m)",
    "arc_length_2d_px": "trace arc length, 2D triplets (px)",
    "depth_fill": "depth fill (grid points with depth in the reference frame)",
}
CSS = """body{font-family:sans-serif;margin:24px;color:#222;max-width:1200px}h1{font-size:22px}
h2{font-size:17px;margin-top:28px;border-bottom:1px solid #ccc}table{border-collapse:collapse;font-size:13px}
td,th{border:1px solid #ccc;padding:3px 7px;text-align:left}.figs{display:flex;flex-wrap:wrap;gap:10px}
.card{display:inline-block;width:270px;margin:6px;font-size:12px;vertical-align:top}.card img{width:270px}
.num{font-size:28px;font-weight:bold;margin-right:28px}"""


def _uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64,{base64.b64encode(data).decode()}"


def _png(fig) -> str:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    return _uri(buf.getvalue(), "image/png")


def _fig(w: float = 4.2, h: float = 2.8):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(figsize=(w, h))


def fig_split(split: dict) -> str:
    fig, ax = _fig()
    n = split["3d"] + split["2d"]
    ours = [split["3d"] / n, split["2d"] / n] if n else [0, 0]
    x = np.arange(2)
    ax.bar(x - 0.2, ours, 0.4, label=f"this output (n={n})", color="#3a7bd5")
    ax.bar(x + 0.2, [split["paper"]["3d"], split["paper"]["2d"]], 0.4, label="paper (about)", color="#bbbbbb")
    ax.set_xticks(x, ["3D", "2D"])
    ax.set_ylim(0, 1)
    ax.set_ylabel("share of triplets")
    ax.legend(fontsize=8)
    ax.set_title("3D / 2D split", fontsize=10)
    return _png(fig)


def fig_reasons(reasons: dict) -> str:
    fig, ax = _fig(6.5, max(2.8, 0.6 + 0.35 * len(reasons)))
    if reasons:
        labels = [r if len(r) < 70 else r[:67] + "..." for r in reasons]
        ax.barh(np.arange(len(reasons)), list(reasons.values()), color="#e07b39")
        ax.set_yticks(np.arange(len(reasons)), labels, fontsize=8)
        ax.invert_yaxis()
        ax.set_xlabel("2D triplets")
    else:
        ax.text(0.5, 0.5, "no 2D triplet", ha="center", va="center")
        ax.set_axis_off()
    ax.set_title("why triplets are 2D (numbers blanked as #)", fontsize=10)
    return _png(fig)


def fig_hist(h: dict, title: str) -> str:
    fig, ax = _fig()
    if h["n"]:
        e = np.asarray(h["edges"])
        ax.bar(e[:-1], h["counts"], width=np.diff(e), align="edge", color="#4caf50", edgecolor="white")
        ax.axvline(h["median"], color="k", ls="--", lw=1, label=f"median {h['median']:.3g}")
        ax.legend(fontsize=8)
        ax.set_ylabel("count")
    else:
        ax.text(0.5, 0.5, "no data", ha="center", va="center")
        ax.set_axis_off()
    ax.set_title(f"{title} (n={h['n']})", fontsize=9)
    return _png(fig)


def _picture(g: dict) -> str:
    """The chunk's trace3d.png / preview.gif when written, else the 2D trace drawn over the rgb."""
    if g.get("_picture"):
        p = Path(g["_picture"])
        return _uri(p.read_bytes(), "image/png" if p.suffix == ".png" else "image/gif")
    import matplotlib.image as mpimg

    fig, ax = _fig(3.6, 2.7)
    ax.imshow(mpimg.imread(g["_rgb"]))
    tr = np.load(g["_trace"])
    for k in range(0, tr.shape[0], 3):
        ax.plot(tr[k, :, 0], tr[k, :, 1], lw=0.8, color="#ffcc00")
    ax.set_axis_off()
    return _png(fig)


def _table(rows: list[dict], cols: list[str]) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in cols)
    body = "".join("<tr>" + "".join(f"<td>{html.escape('' if r.get(c) is None else str(r.get(c)))}</td>"
                                    for c in cols) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _n(k: int, word: str) -> str:
    return f"{k} {word}" + ("" if k == 1 else "s")


def render(data: dict, title: str = "TraceForge report") -> str:
    e = html.escape
    v, s = data["videos"], data["split"]
    figs = [("split", fig_split(s)), ("reasons", fig_reasons(data["reasons_2d"]))]
    dists = [(k, fig_hist(data["distributions"][k], t)) for k, t in DIST_TITLES.items()]
    cards = []
    for g in data["gallery"]:
        links = " ".join(f'<a href="{e(h)}">{e(n)}</a>' for n, h in g["links"].items())
        st = g["stats"]
        cards.append(f'<div class="card"><img alt="{e(g["key"])}" src="{_picture(g)}"><br><b>{e(g["key"])}</b> '
                     f'{e(g["mode"])}<br>visible {st["visible_frac"]}, conf {st["conf"]}, arc {st["arc_length"]}'
                     f'{"<br>" + e(g["reason"]) if g.get("reason") else ""}<br>{links}</div>')
    frac = "n/a" if s["frac_3d"] is None else f"{s['frac_3d']:.0%} 3D / {1 - s['frac_3d']:.0%} 2D"
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{e(title)}</title><style>{CSS}</style></head><body>
<h1>{e(title)}</h1>
<p><span class="num">{_n(v['total'], 'video')}</span><span class="num">{_n(data['chunks'], 'chunk')}</span>
<span class="num">{_n(data['triplets'], 'triplet')}</span> ({v['done']} done, {v['failed']} failed; {e(frac)},
the paper reports about 80 / 20)</p>
<h2>3D / 2D split and why triplets are 2D</h2>
<div class="figs">{''.join(f'<img id="fig-{k}" alt="{k}" src="{u}">' for k, u in figs)}</div>
<h2>Distributions</h2>
<div class="figs">{''.join(f'<img id="fig-{k}" alt="{k}" src="{u}">' for k, u in dists)}</div>
<h2>What each filter keeps</h2>
{_table(data['filters'], ['filter', 'kept', 'of', 'frac'])}
<h2>Per source</h2>
{_table(data['per_source'], ['video_id', 'source', 'kind', 'status', 'chunks', 'triplets', 'n_3d', 'n_2d',
                             'visible_frac', 'conf', 'reason'])}
<h2>Sample triplets</h2>
<div>{''.join(cards) or '<p>no triplet</p>'}</div>
</body></html>
"""
