"""``python -m dreamjax.robot``: the loop a robot runs, as a dry run, and a benchmark.

    python -m dreamjax.robot --weights policy.npz --frames data/sample_robot/frames
    python -m dreamjax.robot --weights policy.npz --video run.mp4 --out actions.csv
    python -m dreamjax.robot --weights policy.npz --camera 0 --max-frames 100
    python -m dreamjax.robot --weights policy.npz --bench

Each frame gives one CSV row: frame, d_alpha_deg, d_v_cm, d_omega_deg, goal_prob,
goal (1 when the goal detector says the target is reached: a robot stops there).
``--bench`` runs single-threaded (BLAS threads pinned to one) and prints frames/s.
"""

from __future__ import annotations

import argparse
import csv
import io
import os
import subprocess
import sys
import time

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


def frames_from(args):
    """Yield (name, BGR frame) from --frames (in natural name order), --video or --camera."""
    import cv2

    from dreamjax.data import natural_order

    if args.frames:
        if not os.path.isdir(args.frames):
            raise FileNotFoundError(f"--frames: folder not found: {args.frames}")
        names = natural_order(n for n in os.listdir(args.frames) if n.lower().endswith(IMAGE_EXTENSIONS))
        if not names:
            raise FileNotFoundError(f"--frames: no image files in {args.frames}")
        for n in names:
            img = cv2.imread(os.path.join(args.frames, n), cv2.IMREAD_COLOR)
            if img is None:
                raise ValueError(f"{os.path.join(args.frames, n)}: could not decode the image")
            yield n, img
        return
    if args.video and not os.path.isfile(args.video):
        raise FileNotFoundError(f"--video: file not found: {args.video}")
    cap = cv2.VideoCapture(args.video if args.video else args.camera)
    if not cap.isOpened():
        raise OSError(f"could not open {'video ' + args.video if args.video else f'camera {args.camera}'}")
    try:
        i = 0
        while True:
            ok, img = cap.read()
            if not ok:
                break
            yield str(i), img
            i += 1
    finally:
        cap.release()


def dry_run(policy, args) -> int:
    """One CSV row per frame, to standard output or to ``--out``, which is written
    atomically (``data.atomic_write``): a run that fails part-way leaves an earlier
    file of that name as it was."""
    from dreamjax.data import atomic_write

    rng = None
    if args.sample:
        import numpy as np

        rng = np.random.default_rng(args.seed)

    def rows(out) -> int:
        w = csv.writer(out)
        w.writerow(["frame", "d_alpha_deg", "d_v_cm", "d_omega_deg", "goal_prob", "goal"])
        n = 0
        for name, img in frames_from(args):
            a, g = policy.act(img, rgb=False, sample=args.sample, rng=rng)
            w.writerow([name, f"{a[0]:.4f}", f"{a[1]:.4f}", f"{a[2]:.4f}", f"{g:.4f}", int(g > policy.goal_threshold)])
            n += 1
            if args.max_frames and n >= args.max_frames:
                break
        return n

    if not args.out:
        return rows(sys.stdout)
    count = []

    def write(f):
        text = io.TextIOWrapper(f, newline="", encoding="utf-8", write_through=True)
        try:
            count.append(rows(text))
        finally:
            text.detach()  # the binary file stays open for atomic_write to sync and rename

    atomic_write(args.out, write)
    print(f"wrote {count[0]} rows to {args.out}", file=sys.stderr)
    return count[0]


def bench(policy, frames: int) -> float:
    """Single-frame act() calls per second on random 64x64-sized BGR frames."""
    import numpy as np

    rng = np.random.default_rng(0)
    imgs = rng.integers(0, 256, (16, policy.size, policy.size, 3), dtype=np.uint8)
    for i in range(10):
        policy.act(imgs[i % 16])
    t0 = time.perf_counter()
    for i in range(frames):
        policy.act(imgs[i % 16])
    return frames / (time.perf_counter() - t0)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m dreamjax.robot", description=__doc__.splitlines()[0])
    parser.add_argument("--weights", required=True, help="policy.npz written by `python -m dreamjax export`")
    src = parser.add_mutually_exclusive_group()
    src.add_argument("--video", help="a video file")
    src.add_argument("--frames", help="a folder of image files, in name order")
    src.add_argument("--camera", type=int, help="an OpenCV camera index")
    src.add_argument("--bench", action="store_true", help="print single-threaded frames/s")
    parser.add_argument("--out", help="CSV file for the actions (default: standard output)")
    parser.add_argument("--max-frames", type=int, default=0)
    parser.add_argument("--sample", action="store_true", help="sample actions instead of the deterministic mean")
    parser.add_argument("--seed", type=int, default=0, help="seed for --sample")
    parser.add_argument("--bench-frames", type=int, default=1000)
    args = parser.parse_args(argv)
    if not (args.video or args.frames or args.camera is not None or args.bench):
        parser.error("give one of --video, --frames, --camera or --bench")
    if args.bench and any(os.environ.get(v) != "1" for v in THREAD_VARS):
        env = {**os.environ, **{v: "1" for v in THREAD_VARS}}  # threads are fixed when numpy loads
        return subprocess.call([sys.executable, "-m", "dreamjax.robot"] + list(argv if argv is not None
                                                                              else sys.argv[1:]), env=env)
    from dreamjax.robot.policy import FrameError, Policy, PolicyFileError

    try:
        policy = Policy.load(args.weights)
        if args.bench:
            fps = bench(policy, args.bench_frames)
            print(f"{args.weights}: {fps:.0f} frames/s single-threaded ({1000 / fps:.2f} ms per frame, "
                  f"{policy.size}x{policy.size} input)")
        else:
            dry_run(policy, args)
    except (PolicyFileError, FrameError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
