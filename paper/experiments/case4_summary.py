"""Recovered runs and mean t_learn / t_recover per tag of case4_harness.py's results
(reads them, runs nothing: the protocol's guard is case4_harness.py's)."""
import collections, json, math, os, sys
recs = [json.loads(l) for l in open(os.path.join(os.environ.get("CASE4_OUT", "results/case4"), "results.jsonl"))]
tags = sys.argv[1:] or sorted({r["tag"] for r in recs})
for tag in tags:
    rs = [r for r in recs if r["tag"] == tag]
    by = collections.defaultdict(dict)
    for r in rs:
        by[(r["sp"], r["change"], r["variant"])][r["seed"]] = r
    tot_ok = tot = 0; trs = []; tls = []
    print(f"== {tag}")
    for k in sorted(by):
        d = by[k]
        cells = []
        for s in sorted(d):
            tr, tl = d[s]["t_recover"], d[s]["t_learn"]
            cells.append(f"s{s}: tl {'—' if tl != tl else int(tl)} tr {'—' if tr != tr else int(tr)}")
            tot += 1; tot_ok += tr == tr
            if tr == tr: trs.append(tr)
            if tl == tl: tls.append(tl)
        print(f"  sp {k[0]:g} {k[1]:10s} {k[2]:10s}: " + " | ".join(cells))
    m = sum(trs) / len(trs) if trs else float("nan")
    print(f"  recovered {tot_ok}/{tot}, mean t_recover (recovered) {m:.0f}, learned {len(tls)}/{tot} mean t_learn {sum(tls)/max(1,len(tls)):.0f}")
