"""``python -m dreamjax <stage> ...``: one entry point for every stage.

Heavy imports happen inside each stage so that ``--help`` is instant.
"""

from __future__ import annotations

import argparse
import sys


def _targets(text: str) -> tuple[str, ...]:
    names = tuple(t.strip() for t in text.split(",") if t.strip())
    if not names:
        raise argparse.ArgumentTypeError("give at least one target name or URDF path")
    return names


def cmd_collect(args):
    from dreamjax.world import collect

    given = dict(episodes=args.episodes, steps=args.steps, seed=args.seed, image_size=args.image_size,
                 targets=args.targets, obstacle=args.obstacle or None, actuation_noise=args.actuation_noise,
                 near_fraction=args.near_fraction, smooth=args.smooth)
    cfg = collect.CollectConfig(**{k: v for k, v in given.items() if v is not None})
    m = collect.collect(args.out, cfg, workers=args.workers, progress=not args.quiet)
    s = m["stats"]
    rate = s["frames_per_s_last_run"]
    print(f"{args.out}: {m['episodes']} episodes, {s['frames']} frames, {s['pairs']} actions; "
          f"goal frames {100 * s['goal_fraction']:.1f}% ({s['episodes_with_goal']} episodes reach a goal)")
    if rate:
        print(f"recorded at {rate:.0f} frames/s with {s['workers']} worker(s)")


def cmd_import(args):
    from dreamjax.world import importing

    m = importing.import_recording(args.out, args.actions, video=args.video, frames=args.frames,
                                   poses_csv=args.poses, goal_csv=args.goal, image_size=args.image_size,
                                   append=args.append)
    print(f"{args.out}: {m['episodes']} episode(s) imported at {m['image_size'][1]}x{m['image_size'][0]}")


def cmd_show(args):
    from dreamjax.world import show

    show.show_recording(args.recording, args.out, episodes=args.episodes, frames=args.frames, seed=args.seed)
    print(f"wrote {args.out}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m dreamjax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="stage", required=True, metavar="<stage>")

    p = sub.add_parser("collect", help="record random-action episodes in the PyBullet office",
                       description="Record random-action episodes in the PyBullet office (paper Section 6.1).")
    p.add_argument("--out", required=True, help="recording folder, e.g. data/office")
    p.add_argument("--episodes", type=int, help="episodes to record (default 400)")
    p.add_argument("--steps", type=int, help="actions per episode (default 100)")
    p.add_argument("--seed", type=int, help="default 0")
    p.add_argument("--image-size", type=int, help="frame side in pixels (default 64; 32, 128, 256 ...)")
    p.add_argument("--targets", type=_targets, default=None,
                   help="comma-separated target names or URDF paths (default: the seven seen targets)")
    p.add_argument("--obstacle", action="store_true", help="a standing pipe between robot and target (Table VIII)")
    p.add_argument("--actuation-noise", type=float, help="relative actuation noise (default 0: off)")
    p.add_argument("--near-fraction", type=float,
                   help="fraction of episodes that start near the target, for goal examples (default 0.8)")
    p.add_argument("--smooth", type=float, help="correlation of successive random actions in [0, 1) (default 0)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: one per core)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_collect)

    p = sub.add_parser("import-recording", help="import a real robot's video/frames + CSVs",
                       description="Turn a robot's own recording into a dreamjax recording (one episode).")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--video", help="video file readable by OpenCV")
    src.add_argument("--frames", help="folder of image files, sorted by name")
    p.add_argument("--actions", required=True, help="CSV with columns d_alpha_deg,d_v_cm,d_omega_deg")
    p.add_argument("--poses", help="CSV with columns x_m,y_m,theta_rad (frames rows)")
    p.add_argument("--goal", help="CSV with column goal, 0/1 (frames rows)")
    p.add_argument("--out", required=True, help="recording folder")
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--append", action="store_true", help="add an episode to an existing imported recording")
    p.set_defaults(func=cmd_import)

    p = sub.add_parser("show", help="draw a recording: frame strips and a top-down map",
                       description="Draw a few episodes as frame strips and a map of all trajectories.")
    p.add_argument("recording", help="recording folder")
    p.add_argument("--out", required=True, help="picture file, e.g. office.png")
    p.add_argument("--episodes", type=int, default=4)
    p.add_argument("--frames", type=int, default=10, help="frames per strip")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_show)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from dreamjax.data import RecordingError

    try:
        args.func(args)
    except (RecordingError, ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: finished work is saved; rerun the same command to continue", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
