"""Retrieval benchmark: trajectory accuracy on held-out recordings, FAISS latency and recall by size.

Part 1 (accuracy): a knowledge base built from the training recordings is queried
with windows of the HELD-OUT recordings.  The neighbours' futures (relative offsets)
are placed at the query's position and compared with what the driver actually did:
error [m] at each plan step, ADE (mean over the steps) and FDE (last step), for the
nearest neighbour and for the mean of the three, against a constant-velocity
baseline, for numeric features vs text embeddings, with and without the maneuver
filter (filter = the true maneuver: the oracle command the service would get from
the RL policy).

Part 2 (speed): query latency p50/p99 (one query at a time, one thread) and recall@3
against exact search, for exact (Flat) vs approximate (IVF, HNSW) indexes, at
knowledge-base sizes 10k, 100k, 1M windows.  Windows come from real recordings
(training ids plus any --extra-recordings), cut with a smaller stride where a size
needs more; only if that is still short are the missing windows made by jittering
real ones (printed when it happens).

    .venv/bin/python bench/retrieval.py --quick    # a few minutes: sizes 10k and 100k
    .venv/bin/python bench/retrieval.py            # sizes 10k, 100k, 1M (longer)
"""

from __future__ import annotations

import argparse
import datetime as dt
import logging
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import faiss  # noqa: E402
import numpy as np  # noqa: E402

from client.models import ACTION_ORDER, Action  # noqa: E402
from service.retrieval.embed import TextEmbedConfig  # noqa: E402
from service.retrieval.features import FLAG_FEATURES, col  # noqa: E402
from service.retrieval.index import IndexConfig, build_index  # noqa: E402
from service.retrieval.kb import STATE_KEYS, KBConfig, KnowledgeBase, build_from_windows  # noqa: E402
from service.retrieval.windows import MANEUVER_CODES, WindowConfig, Windows  # noqa: E402
from sim.data.highd import Recording, read_folder  # noqa: E402
from sim.data.sample import HELDOUT_IDS, SAMPLE_DIR, TRAIN_IDS  # noqa: E402
from training.windows import build_windows_many, observation_at  # noqa: E402

log = logging.getLogger("bench.retrieval")
LC_CODES = (MANEUVER_CODES[Action.LLC], MANEUVER_CODES[Action.RLC])


from _common import cpu_name  # noqa: E402  (bench/ is sys.path[0] when run as a script)


def pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q))


# ---------------------------------------------------------------------------------
# Part 1: accuracy
# ---------------------------------------------------------------------------------

def truth(w: Windows) -> np.ndarray:
    return np.stack([w.future_dx_m, w.future_dy_m], axis=-1)  # (n, H, 2)


def constant_velocity(w: Windows, plan_step_s: float) -> np.ndarray:
    t = plan_step_s * np.arange(1, w.future_dx_m.shape[1] + 1)
    v = np.stack([w.raw[:, col("vx_mps")], w.raw[:, col("vy_mps")]], axis=-1)  # (n, 2)
    return v[:, None, :] * t[None, :, None]


def knn_predictions(kb: KnowledgeBase, vectors: np.ndarray, w: Windows, filtered: bool,
                    plan_step_s: float) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Predicted futures (n, H, 2) per variant, and the nearest neighbour's maneuver code.

    Variants: the nearest neighbour's future or the mean of the three, each aligned
    to the query by position only (the relative offsets as stored), or by position
    and speed (the neighbour's deviation from its own constant-velocity motion added
    to the query's constant-velocity motion).
    """
    rows = np.full((len(w), 3), -1, dtype=np.int64)
    if filtered:
        for code, action in enumerate(ACTION_ORDER):
            sel = np.flatnonzero(w.maneuver == code)
            if len(sel):
                rows[sel] = kb.search_batch(vectors[sel], 3, action)[1]
    else:
        rows = kb.search_batch(vectors, 3)[1]
    if np.any(rows < 0):
        raise RuntimeError("a maneuver has fewer than 3 windows in the knowledge base")
    fut = np.stack([kb.meta["future_dx_m"][rows], kb.meta["future_dy_m"][rows]], axis=-1)  # (n, 3, H, 2)
    t = plan_step_s * np.arange(1, fut.shape[2] + 1)
    nb_v = kb.meta["state"][rows][..., [STATE_KEYS.index("vx_mps"), STATE_KEYS.index("vy_mps")]]  # (n, 3, 2)
    q_v = np.stack([w.raw[:, col("vx_mps")], w.raw[:, col("vy_mps")]], axis=-1)  # (n, 2)
    fut_v = fut + (q_v[:, None, None, :] - nb_v[:, :, None, :]) * t[None, None, :, None]
    preds = {"nearest": fut[:, 0], "mean of 3": fut.mean(axis=1),
             "nearest, speed-aligned": fut_v[:, 0], "mean of 3, speed-aligned": fut_v.mean(axis=1)}
    return preds, kb.meta["maneuver"][rows[:, 0]]


def error_row(name: str, pred: np.ndarray, true: np.ndarray, cv_ade: float | None,
              man_acc: float | None = None) -> str:
    err = np.linalg.norm(pred - true, axis=-1)  # (n, H)
    per_step = err.mean(axis=0)
    ade, fde = float(err.mean()), float(err[:, -1].mean())
    lat = float(np.abs(pred[:, -1, 1] - true[:, -1, 1]).mean())
    med = float(np.median(err.mean(axis=1)))
    ratio = f"{ade / cv_ade:6.2f}" if cv_ade else "  1.00"
    acc = f"{man_acc:7.1%}" if man_acc is not None else "      -"
    return (f"  {name:<46s}" + "".join(f"{e:8.2f}" for e in per_step) +
            f"{ade:8.2f}{med:8.2f}{fde:8.2f}{lat:9.2f}{ratio}{acc}")


def accuracy_table(title: str, methods: list[tuple[str, np.ndarray, float | None]], true: np.ndarray,
                   cv: np.ndarray, plan_step_s: float, counts: str) -> None:
    h = true.shape[1]
    steps = "".join(f"{f'e@{(k + 1) * plan_step_s:g}s':>8s}" for k in range(h))
    print(f"\n{title} ({counts})")
    print(f"  {'method':<46s}{steps}{'ADE':>8s}{'ADE p50':>8s}{'FDE':>8s}{'FDE_lat':>9s}{'ADE/CV':>7s}"
          f"{'man.ok':>7s}")
    cv_ade = float(np.linalg.norm(cv - true, axis=-1).mean())
    print(error_row("constant velocity", cv, true, None))
    for name, pred, acc in methods:
        print(error_row(name, pred, true, cv_ade, acc))


def part_accuracy(args: argparse.Namespace, train: list[Recording], held: list[Recording],
                  rng: np.random.Generator) -> KnowledgeBase:
    wcfg = WindowConfig(plan_step_s=args.plan_step_s, stride_frames=args.stride)
    kb_w = build_windows_many(train, wcfg, progress=False)
    q_w = build_windows_many(held, WindowConfig(plan_step_s=args.plan_step_s,
                                                stride_frames=args.query_stride), progress=False)
    lc = np.flatnonzero(np.isin(q_w.maneuver, LC_CODES))
    mix = rng.choice(len(q_w), min(len(q_w), args.queries), replace=False)
    lc = rng.choice(lc, min(len(lc), args.queries), replace=False) if len(lc) else lc
    evalset = np.union1d(mix, lc)
    q = q_w.subset(evalset)
    pos_mix, pos_lc = np.searchsorted(evalset, mix), np.searchsorted(evalset, lc)
    print(f"\n== Part 1: trajectory accuracy on held-out recordings {args.heldout_ids} ==")
    print(f"knowledge base: {len(kb_w)} windows from recordings {args.train_ids} (stride {args.stride} frames, "
          f"{ {a.value: n for a, n in kb_w.counts().items()} }), exact Flat index, numeric features "
          f"(dim {kb_w.raw.shape[1]})")
    print(f"queries: {len(mix)} random held-out windows (natural maneuver mix) + {len(lc)} held-out lane-change "
          f"windows (query stride {args.query_stride} frames); plan step {args.plan_step_s:g} s")
    print("errors: Euclidean position error [m] at each step, mean over queries (ADE p50: median over "
          "queries); FDE_lat = mean lateral error at the last step; man.ok = the nearest neighbour's "
          "maneuver is the true one; filtered = only windows of the true maneuver (the oracle command).  "
          "Alignment: futures are stored relative to the window's position, "
          "so 'nearest' places them at the query's position; 'speed-aligned' also replaces the neighbour's "
          "constant-velocity part by the query's: pred = v_query t + (offset_nb - v_nb t)")

    t0 = time.perf_counter()
    kb = build_from_windows(kb_w, KBConfig(window=wcfg, index=IndexConfig(kind="flat")), progress=False)
    qv = kb.vectorise(q.raw)
    true, cv = truth(q), constant_velocity(q, args.plan_step_s)
    methods: dict[str, tuple[np.ndarray, np.ndarray | None]] = {}  # name -> (prediction, nearest's maneuver)
    for filtered in (False, True):
        tag = "filtered" if filtered else "unfiltered"
        preds, man = knn_predictions(kb, qv, q, filtered, args.plan_step_s)
        for variant, pred in preds.items():
            methods[f"numeric {variant}, {tag}"] = (pred, None if filtered or variant != "nearest" else man)
    log.info("numeric part took %.1f s", time.perf_counter() - t0)

    for title, pos in (("all held-out queries (natural mix)", pos_mix), ("lane-change queries only", pos_lc)):
        if len(pos) == 0:
            continue
        counts = f"{len(pos)} queries: " + ", ".join(
            f"{a.value} {int(np.sum(q.maneuver[pos] == c))}" for c, a in enumerate(ACTION_ORDER))
        rows = [(name, pred[pos], None if man is None else float(np.mean(man[pos] == q.maneuver[pos])))
                for name, (pred, man) in methods.items()]
        accuracy_table(title, rows, true[pos], cv[pos], args.plan_step_s, counts)

    # Text embeddings vs numeric on the same (smaller) knowledge base: encoding is slow on CPU.
    if args.text_kb > 0:
        # Random subset, stratified by maneuver, with at least 20 windows of each (lane
        # changes are ~2 % of windows; a tiny subset would otherwise miss one).
        frac = min(1.0, args.text_kb / len(kb_w))
        sub = []
        for code in range(len(ACTION_ORDER)):
            rows = np.flatnonzero(kb_w.maneuver == code)
            take = min(len(rows), max(20, int(round(frac * len(rows)))))
            sub.append(rng.choice(rows, take, replace=False))
        small_w = kb_w.subset(np.sort(np.concatenate(sub)))
        tq = rng.choice(len(q), min(len(q), args.text_queries), replace=False)
        tq_w = q.subset(np.sort(tq))
        t0 = time.perf_counter()
        text_cfg = TextEmbedConfig(batch_size=128, torch_threads=args.threads)
        kb_text = build_from_windows(small_w, KBConfig(window=wcfg, index=IndexConfig(kind="flat"),
                                                       embedding="text", text=text_cfg), progress=False)
        enc_kb_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        tqv = kb_text.vectorise(tq_w.raw)
        enc_q_s = time.perf_counter() - t0
        kb_num = build_from_windows(small_w, KBConfig(window=wcfg, index=IndexConfig(kind="flat")),
                                    progress=False)
        nqv = kb_num.vectorise(tq_w.raw)
        true_t, cv_t = truth(tq_w), constant_velocity(tq_w, args.plan_step_s)
        rows = []
        for filtered in (False, True):
            tag = "filtered" if filtered else "unfiltered"
            for name, k, v in (("numeric", kb_num, nqv), ("text MiniLM", kb_text, tqv)):
                preds, man = knn_predictions(k, v, tq_w, filtered, args.plan_step_s)
                for variant, pred in preds.items():
                    acc = None if filtered or variant != "nearest" else float(np.mean(man == tq_w.maneuver))
                    rows.append((f"{name} {variant}, {tag}", pred, acc))
        print(f"\nnumeric vs text embeddings (all-MiniLM-L6-v2, dim 384) on the same {len(small_w)}-window "
              f"random subset of the knowledge base ({ {a.value: n for a, n in small_w.counts().items()} }); "
              f"encoding took {enc_kb_s:.1f} s for the knowledge base "
              f"({len(small_w) / enc_kb_s:.0f} texts/s, {args.threads} torch thread(s)) and {enc_q_s:.1f} s for "
              f"the queries")
        counts = f"{len(tq_w)} random queries from the evaluation set: " + ", ".join(
            f"{a.value} {int(np.sum(tq_w.maneuver == c))}" for c, a in enumerate(ACTION_ORDER))
        accuracy_table("numeric vs text", rows, true_t, cv_t, args.plan_step_s, counts)

        # End-to-end Retriever latency: features(obs) + search(k=3), one observation at a time.
        print("\nRetriever.features(obs) + search(k=3) through KnowledgeBase, one at a time, "
              f"{min(len(tq_w), 200)} held-out observations:")
        by_id = {r.recording_id: r for r in held}
        obs = [observation_at(by_id[int(tq_w.recording_id[i])], int(tq_w.vehicle_id[i]), int(tq_w.frame[i]))
               for i in range(min(len(tq_w), 200))]
        for name, k in ((f"numeric, Flat over {len(kb)} windows", kb), (f"text, Flat over {len(kb_text)} windows",
                                                                        kb_text)):
            ts_f, ts_s = [], []
            for o in obs:
                t0 = time.perf_counter()
                f = k.features(o)
                t1 = time.perf_counter()
                k.search(f, 3)
                ts_s.append(time.perf_counter() - t1)
                ts_f.append(t1 - t0)
            print(f"  {name:<36s} features p50 {pct(ts_f, 50) * 1e3:7.3f} ms  search p50 "
                  f"{pct(ts_s, 50) * 1e3:7.3f} ms  p99 {pct(ts_s, 99) * 1e3:7.3f} ms")
    return kb


# ---------------------------------------------------------------------------------
# Part 2: latency and recall by size
# ---------------------------------------------------------------------------------

def window_pool(recordings: list[Recording], need: int, plan_step_s: float, kb: KnowledgeBase,
                rng: np.random.Generator) -> tuple[np.ndarray, str]:
    """``need`` normalised KB vectors from real windows (smaller strides as needed), and how."""
    for stride in (10, 5, 2, 1):
        w = build_windows_many(recordings, WindowConfig(plan_step_s=plan_step_s, stride_frames=stride),
                               progress=False)
        if len(w) >= need:
            break
    vec = kb.vectorise(w.raw)
    how = f"{len(w)} real windows at stride {stride} frames from {len(recordings)} recordings"
    if len(vec) >= need:
        return vec[rng.choice(len(vec), need, replace=False)], how
    # Last resort: jitter copies of real windows (continuous features only, flags kept).
    extra = need - len(vec)
    base = vec[rng.integers(0, len(vec), extra)]
    noise = rng.normal(0.0, 0.1, size=base.shape).astype(np.float32)
    noise[:, [col(n) for n in FLAG_FEATURES]] = 0.0
    how += (f" + {extra} AUGMENTED windows (copies of random real windows plus N(0, 0.1^2) noise in "
            f"normalised units on every continuous feature; flags unchanged)")
    return np.concatenate([vec, base + noise]), how


def timed_queries(index: faiss.Index, queries: np.ndarray,
                  k: int = 3) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Per-query latency [ms] (one query per call, one thread) and the (distances, ids) found."""
    faiss.omp_set_num_threads(1)
    ts = np.empty(len(queries))
    ids = np.empty((len(queries), k), dtype=np.int64)
    dist = np.empty((len(queries), k), dtype=np.float32)
    for i in range(len(queries)):
        q = queries[i:i + 1]
        t0 = time.perf_counter()
        d, idx = index.search(q, k)
        ts[i] = time.perf_counter() - t0
        ids[i], dist[i] = idx[0], d[0]
    return ts * 1e3, (dist, ids)


def recalls(found: tuple[np.ndarray, np.ndarray], exact: tuple[np.ndarray, np.ndarray], x: np.ndarray,
            queries: np.ndarray) -> tuple[float, float]:
    """(recall@k by id, tie-aware recall@k).

    By id: |found ids & exact ids| / k.  Tie-aware: a found window counts when its
    distance is within the exact k-th distance (windows of one vehicle in consecutive
    frames can be exact duplicates, so which of several tied ids is "the" neighbour is
    arbitrary).  Distances are recomputed in float64 for both sides: FAISS's batched
    exact search computes them by matrix products, whose rounding differs from the
    direct differences of IVF / HNSW.
    """
    (_, fi), (_, ei) = found, exact
    k = ei.shape[1]
    by_id = float(np.mean([len(set(f) & set(e)) / k for f, e in zip(fi, ei)]))
    q = queries.astype(np.float64)[:, None, :]
    d_exact = ((x[ei].astype(np.float64) - q) ** 2).sum(-1)
    d_found = np.where(fi >= 0, ((x[np.clip(fi, 0, None)].astype(np.float64) - q) ** 2).sum(-1), np.inf)
    kth = d_exact.max(axis=1, keepdims=True)
    tie = float(np.mean(np.sum(d_found <= kth * (1 + 1e-9) + 1e-12, axis=1) / k))
    return by_id, tie


def part_speed(args: argparse.Namespace, recordings: list[Recording], kb: KnowledgeBase,
               queries: np.ndarray, rng: np.random.Generator) -> None:
    sizes = [int(s) for s in args.sizes.split(",")]
    print("\n== Part 2: query latency and recall@3 by knowledge-base size ==")
    print(f"one query at a time, faiss.omp_set_num_threads(1) for queries ({args.build_threads} threads to "
          f"build); {len(queries)} held-out windows as queries; dim {queries.shape[1]}; against IndexFlatL2: "
          f"rec@3 id = |top-3 ids found & exact top-3 ids| / 3; rec@3 tie = share of the 3 found whose "
          f"distance is within the exact 3rd distance (ties among duplicate windows count)")
    pool, how = window_pool(recordings, max(sizes), args.plan_step_s, kb, rng)
    print(f"windows: {how}")
    print(f"  {'size':>8s}  {'index':<34s}{'build s':>9s}{'p50 ms':>9s}{'p99 ms':>9s}{'rec@3 id':>10s}"
          f"{'rec@3 tie':>10s}{'p50 vs flat':>12s}")
    for size in sizes:
        x = np.ascontiguousarray(pool[rng.choice(len(pool), size, replace=False)] if size < len(pool) else pool)
        faiss.omp_set_num_threads(args.build_threads)
        t0 = time.perf_counter()
        flat = build_index(x, IndexConfig(kind="flat"))
        b_flat = time.perf_counter() - t0
        exact = flat.search(queries, 3)  # ground truth, batched
        ts, _ = timed_queries(flat, queries)
        flat_p50 = pct(ts, 50)
        dup = float(np.mean(np.isclose(exact[0][:, 0], exact[0][:, 2])))
        print(f"  {size:8d}  {'Flat (exact)':<34s}{b_flat:9.1f}{flat_p50:9.3f}{pct(ts, 99):9.3f}{1.0:10.3f}"
              f"{1.0:10.3f}{1.0:12.2f}   (queries whose 1st and 3rd exact distances tie: {dup:.0%})")
        faiss.omp_set_num_threads(args.build_threads)
        cfg = IndexConfig(kind="ivf")
        t0 = time.perf_counter()
        ivf = build_index(x, cfg)
        b_ivf = time.perf_counter() - t0
        nlist = faiss.extract_index_ivf(ivf).nlist
        for nprobe in (1, 4, 8, 16, 32):
            ivf.nprobe = min(nprobe, nlist)
            ts, found = timed_queries(ivf, queries)
            r_id, r_tie = recalls(found, exact, x, queries)
            print(f"  {size:8d}  {f'IVFFlat nlist={nlist} nprobe={nprobe}':<34s}{b_ivf:9.1f}{pct(ts, 50):9.3f}"
                  f"{pct(ts, 99):9.3f}{r_id:10.3f}{r_tie:10.3f}{pct(ts, 50) / flat_p50:12.2f}")
        if size > args.hnsw_max:
            print(f"  {size:8d}  HNSW skipped (size > --hnsw-max {args.hnsw_max})")
            continue
        faiss.omp_set_num_threads(args.build_threads)
        cfg = IndexConfig(kind="hnsw", hnsw_m=args.hnsw_m, hnsw_ef_construction=args.ef_construction)
        t0 = time.perf_counter()
        hnsw = build_index(x, cfg)
        b_h = time.perf_counter() - t0
        for ef in (16, 32, 64, 128):
            hnsw.hnsw.efSearch = ef
            ts, found = timed_queries(hnsw, queries)
            r_id, r_tie = recalls(found, exact, x, queries)
            name = f"HNSW M={args.hnsw_m} efC={args.ef_construction} efS={ef}"
            print(f"  {size:8d}  {name:<34s}{b_h:9.1f}{pct(ts, 50):9.3f}{pct(ts, 99):9.3f}"
                  f"{r_id:10.3f}{r_tie:10.3f}{pct(ts, 50) / flat_p50:12.2f}")
        sys.stdout.flush()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes: a few minutes")
    ap.add_argument("--recordings", type=Path, default=SAMPLE_DIR, help="folder of the train/held-out recordings")
    ap.add_argument("--train-ids", default=",".join(map(str, TRAIN_IDS)))
    ap.add_argument("--heldout-ids", default=",".join(map(str, HELDOUT_IDS)))
    ap.add_argument("--extra-recordings", type=Path, default=None,
                    help="folder of more recordings (e.g. `highwayllm data generate`) for the size sweep only")
    ap.add_argument("--plan-step-s", type=float, default=1.0)
    ap.add_argument("--stride", type=int, default=10, help="knowledge-base window stride [frames]")
    ap.add_argument("--query-stride", type=int, default=25, help="held-out query stride [frames]")
    ap.add_argument("--queries", type=int, default=None, help="accuracy queries (each of mix / lane changes)")
    ap.add_argument("--text-kb", type=int, default=None, help="windows in the text-embedding comparison")
    ap.add_argument("--text-queries", type=int, default=None)
    ap.add_argument("--sizes", default=None, help="comma-separated knowledge-base sizes")
    ap.add_argument("--latency-queries", type=int, default=None)
    ap.add_argument("--hnsw-m", type=int, default=32)
    ap.add_argument("--ef-construction", type=int, default=40)
    ap.add_argument("--hnsw-max", type=int, default=2_000_000, help="skip HNSW above this size")
    ap.add_argument("--threads", type=int, default=1, help="torch threads for text encoding")
    ap.add_argument("--build-threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--skip-accuracy", action="store_true")
    args = ap.parse_args(argv)
    q = args.quick
    args.queries = args.queries or (400 if q else 2000)
    args.text_kb = args.text_kb if args.text_kb is not None else (1500 if q else 10000)
    args.text_queries = args.text_queries or (200 if q else 1000)
    args.sizes = args.sizes or ("10000,100000" if q else "10000,100000,1000000")
    args.latency_queries = args.latency_queries or (300 if q else 1000)
    args.train_ids = [int(s) for s in args.train_ids.split(",")]
    args.heldout_ids = [int(s) for s in args.heldout_ids.split(",")]
    if set(args.train_ids) & set(args.heldout_ids):
        ap.error("--train-ids and --heldout-ids overlap")
    logging.basicConfig(level=logging.WARNING)
    import torch

    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(args.seed)
    print(f"bench/retrieval.py  {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC  "
          f"{'--quick' if q else 'full'}  argv: {' '.join(sys.argv[1:]) or '(none)'}")
    print(f"machine: {cpu_name()}, {os.cpu_count()} cores (shared), Python {platform.python_version()}, "
          f"faiss {faiss.__version__}, numpy {np.__version__}, torch {torch.__version__}; "
          f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}, query threads 1; load average "
          f"{' '.join(f'{v:.1f}' for v in os.getloadavg())} at start")
    t_all = time.perf_counter()
    train = read_folder(args.recordings, args.train_ids)
    held = read_folder(args.recordings, args.heldout_ids)
    kb = None
    if not args.skip_accuracy:
        kb = part_accuracy(args, train, held, rng)
    if kb is None:
        kb = build_from_windows(build_windows_many(train, WindowConfig(plan_step_s=args.plan_step_s,
                                                                       stride_frames=args.stride), progress=False),
                                KBConfig(index=IndexConfig(kind="flat")), progress=False)
    q_w = build_windows_many(held, WindowConfig(plan_step_s=args.plan_step_s, stride_frames=args.query_stride),
                             progress=False)
    queries = kb.vectorise(q_w.raw[rng.choice(len(q_w), min(len(q_w), args.latency_queries), replace=False)])
    size_recs = train + (read_folder(args.extra_recordings) if args.extra_recordings else [])
    part_speed(args, size_recs, kb, np.ascontiguousarray(queries), rng)
    print(f"\ntotal {time.perf_counter() - t_all:.0f} s; load average "
          f"{' '.join(f'{v:.1f}' for v in os.getloadavg())} at the end (other work on the shared cores "
          f"inflates p99 and build times)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
