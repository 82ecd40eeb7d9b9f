"""``python -m dreamjax <stage> ...``: one entry point for every stage.

Heavy imports happen inside each stage so that ``--help`` is instant.
"""

from __future__ import annotations

import argparse
import os
import sys


def _targets(text: str) -> tuple[str, ...]:
    """Comma-separated names or URDF paths; 'seen', 'unseen' and 'unseen-wide' name the built-in sets."""
    from dreamjax.world import office

    sets = {"seen": office.SEEN_TARGETS, "unseen": office.UNSEEN_TARGETS, "unseen-wide": office.WIDE_UNSEEN_TARGETS}
    names = tuple(n for t in text.split(",") if t.strip() for n in sets.get(t.strip(), (t.strip(),)))
    if not names:
        raise argparse.ArgumentTypeError("give at least one target name or URDF path")
    return names


def _gap(text: str) -> tuple[float, float]:
    """'LO,HI' in metres."""
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"give two distances in metres as LO,HI, got {text!r}") from None
    return lo, hi


def cmd_collect(args):
    from dreamjax import recipes
    from dreamjax.world import collect

    given = dict(episodes=args.episodes, steps=args.steps, seed=args.seed, image_size=args.image_size,
                 targets=args.targets, obstacle=args.obstacle or None, obstacle_share=args.obstacle_share,
                 actuation_noise=args.actuation_noise, near_fraction=args.near_fraction,
                 far_fraction=args.far_fraction, far_gap=args.far_gap,
                 smooth=args.smooth, straight_fraction=args.straight_fraction, straight_run=args.straight_run,
                 segmentation=args.segmentation, policy=args.policy, policy_share=args.policy_share)
    cfg = recipes.collect_config(args.recipe, **{k: v for k, v in given.items() if v is not None})
    driver = None
    if cfg.policy:
        from dreamjax.robot import Policy

        policy = Policy.load(cfg.policy)
        driver = lambda image: policy.act(image, rgb=True)[0]
    m = collect.collect(args.out, cfg, workers=args.workers, progress=not args.quiet, driver=driver)
    s = m["stats"]
    rate = s["frames_per_s_last_run"]
    print(f"{args.out}: {m['episodes']} episodes, {s['frames']} frames, {s['pairs']} actions; "
          f"goal frames {100 * s['goal_fraction']:.1f}% ({s['episodes_with_goal']} episodes reach a goal)")
    if rate:
        print(f"recorded at {rate:.0f} frames/s with {s['workers']} worker(s)")


def cmd_merge(args):
    from dreamjax import data

    m = data.merge(args.out, args.recordings)
    print(f"{args.out}: {m['episodes']} episodes from " + ", ".join(f"{p['root']} ({p['episodes']})" for p in m["parts"]))


def cmd_import(args):
    from dreamjax.world import importing

    m = importing.import_recording(args.out, args.actions, video=args.video, frames=args.frames,
                                   poses_csv=args.poses, goal_csv=args.goal, image_size=args.image_size,
                                   append=args.append)
    for note in m["sources"][-1].get("notes", []):
        print(f"note: {note}")
    print(f"{args.out}: {m['episodes']} episode(s) imported at {m['image_size'][1]}x{m['image_size'][0]}")


def cmd_show(args):
    from dreamjax.world import show

    show.show_recording(args.recording, args.out, episodes=args.episodes, frames=args.frames, seed=args.seed)
    print(f"wrote {args.out}")


def cmd_train_model(args):
    from dreamjax import config as C
    from dreamjax import recipes, runs
    from dreamjax.dream import train

    if args.resume and os.path.exists(os.path.join(args.out, "config.json")):
        saved = runs.read_json(os.path.join(args.out, "config.json"))["config"]
        cfg = C.from_dict(train.DreamConfig, saved)
        if args.data or args.recipe or any(not o.startswith("train.transition_epochs=") for o in args.overrides):
            raise ValueError("--resume continues a run with its own config: give no --data or --recipe, and no "
                             "--set but train.transition_epochs=N (to add transition epochs to a trained run)")
        cfg = C.apply_overrides(cfg, args.overrides)
    else:
        if not args.data:
            raise ValueError("--data is required for a new run")
        cfg = recipes.model_config(args.recipe, args.data, args.overrides)
    last = train.train(args.out, cfg, resume=args.resume, progress=not args.quiet)
    print(f"{args.out}: trained {last.get('epoch', 0)} epochs; last val losses {last.get('val')}")


def cmd_evaluate_model(args):
    from dreamjax import data
    from dreamjax.diagnose import report

    m = report.model_report(args.model, args.data, args.seed, args.plans, args.smoothness, args.plans_picture)
    print(report.format_report(m))
    if args.json:
        data.write_json(args.json, m)
        print(f"wrote {args.json}")


def cmd_dream(args):
    from dreamjax import data, draw
    from dreamjax.diagnose import pictures
    from dreamjax.dream import train

    model, params, cfg = train.load_run(args.model)
    rec = data.load(args.data or cfg.data)
    img = pictures.dream_picture(model, params, rec, steps=args.steps, rows=args.rows, seed=args.seed,
                                 episode=args.episode)
    draw.save(args.out, img)
    print(f"wrote {args.out}")


def _sweeps(items) -> dict:
    """``["rl.lr=0.003,0.01", "turn=0,0.5"]`` -> ``{"rl.lr": [0.003, 0.01], "turn": [0.0, 0.5]}``,
    with an error that names --sweep."""
    out = {}
    for item in items or ():
        name, _, text = item.partition("=")
        try:
            out[name.strip()] = [float(v) for v in text.split(",")]
        except ValueError:
            raise ValueError(f"--sweep takes field=v1,v2,... with numbers, e.g. rl.lr=0.003,0.01; got {item!r}") \
                from None
        if not name.strip() or name.strip() in list(out)[:-1]:
            raise ValueError(f"--sweep {item!r}: name each field once")
    return out


def cmd_learn(args):
    from dreamjax import config as C
    from dreamjax import recipes, runs
    from dreamjax.learn import common, run

    seeds = C.seeds(args.seeds) if args.seeds else None
    values = _sweeps(args.sweep)
    saved = next((os.path.join(args.out, f) for f in ("config.json", run.SWEEP_FILE)
                  if os.path.exists(os.path.join(args.out, f))), None)
    if args.resume and saved:
        if (args.overrides or args.model or args.algo or args.task or args.starts or args.seeds or args.recipe
                or args.sweep):
            raise ValueError("--resume continues a run with its own config: give only --out")
        record = runs.read_json(saved)
        cfg, seeds = C.from_dict(common.LearnConfig, record["config"]), record.get("seeds")
        values = record.get("values", {})
    else:
        given = {k: v for k, v in dict(model=args.model, algo=args.algo, task=args.task, starts=args.starts).items()
                 if v is not None}
        name = args.recipe or (args.model and runs.recipe_of(args.model))
        cfg = recipes.learn_config(name, args.overrides, **given)
    if seeds is None and not values:
        finished = [(args.out, run.learn(args.out, cfg, resume=args.resume, progress=not args.quiet))]
    else:
        seeds = seeds or [cfg.seed]
        lasts = run.sweep(args.out, cfg, seeds, resume=args.resume, progress=not args.quiet, values=values)
        finished = [(folder, last) for (folder, _), last in zip(run.members(args.out, cfg, seeds, values), lasts)]
    for out, last in finished:
        if last:
            print(f"{out}: {cfg.algo} ({cfg.task}, {cfg.starts} starts) after {last['update']} updates: mean dreamed "
                  f"return {last['return']:.2f}" + (f", goal rate {last['goal_rate']:.2f}" if "goal_rate" in last
                                                     else ""))
        else:
            print(f"{out}: {cfg.algo} needs no learning; its config is saved for evaluate")
    if len(finished) > 1 and finished[0][1]:
        for point in runs.read_json(os.path.join(args.out, run.SUMMARY_FILE))["points"]:
            r = point["return"]
            print(f"{os.path.join(args.out, point['folder'])}: mean dreamed return over {len(seeds)} seeds "
                  f"{r['mean']:.2f} +- {r['std']:.2f} (" + ", ".join(f"{x:.2f}" for x in r["members"]) + ")")


def cmd_evaluate(args):
    from dreamjax import recipes, runs
    from dreamjax.evaluate import run

    trials = args.trials
    if trials is None:
        own = runs.recipe_of(args.policy) or "paper"
        trials = getattr(recipes.evaluate_config(args.recipe or own), f"{args.mode}_trials")
    result = run.evaluate_policy(args.policy, args.mode, trials, args.seed, args.data, args.targets, args.obstacle,
                                 args.export, args.precision, args.dream_replay, args.json, args.plot,
                                 model=args.model, stop=args.stop, progress=not args.quiet)
    print(run.format_result(result))


def cmd_export(args):
    from dreamjax import export

    meta = export.export(args.policy, args.out, model_run=args.model)
    n = len(meta["arrays"])
    print(f"wrote {args.out} ({n} arrays) and {os.path.splitext(args.out)[0]}.json; run it on the robot with "
          f"`python -m dreamjax.robot --weights {args.out} --camera 0`")


def cmd_quickstart(args):
    from dreamjax import quickstart

    summary = quickstart.quickstart(args.out, recipe=args.recipe or "quick", seed=args.seed, progress=not args.quiet)
    print(quickstart.format_summary(summary))


def cmd_recipes(args):
    from dreamjax import recipes

    print(recipes.format_list(recipes.describe()))


def cmd_bench(args):
    from dreamjax import bench, data

    if args.what == "train-model":
        r = bench.bench_train_model(batch=args.batch or 64, steps=args.steps or 5, variant=args.variant,
                                    plain=not args.no_plain, malloc=not args.no_malloc)
        print(f"train step, {r['variant']} model, batch {r['batch']}: {r['fast_pairs_per_s']:.0f} pairs/s "
              f"({r['fast_step_s'] * 1000:.0f} ms/step) in the matmul forms")
        if "plain_step_s" in r:
            print(f"  plain lax.conv forms: {r['plain_pairs_per_s']:.1f} pairs/s; matmul forms {r['speedup']:.1f}x faster")
        if "system_malloc_step_s" in r:
            mine = "freed memory kept (memory.py)" if r["kept_memory"] else "glibc's defaults too"
            print(f"  glibc's malloc defaults (DREAMJAX_MALLOC=system, a fresh process): "
                  f"{r['system_malloc_pairs_per_s']:.0f} pairs/s; this process, {mine}: {r['malloc_speedup']:.2f}x that")
        print(f"  the paper's schedule (20 epochs x 5,000 actions) at this rate: {r['paper_schedule_s'] / 60:.1f} min")
        print(f"  {r['flops_per_pair'] / 1e6:.0f} MFLOP per pair (XLA's count); large float32 matmul here: "
              f"{r['matmul_flops_per_s'] / 1e9:.0f} GFLOP/s; the step reaches {100 * r['roofline_fraction']:.0f}% "
              f"of it; the schedule at that roofline: {r['roofline_schedule_s'] / 60:.1f} min")
    if args.what == "train-recipe":
        r = bench.bench_train_recipe(args.recipe or "approach", steps=args.steps or 5)
        print(f"train-model steps of the {r['recipe']} recipe (batch {r['batch']}, {r['rollout_steps']}-step windows):")
        print(f"  joint step {r['joint_step_s'] * 1000:.0f} ms; transition-only step from the images "
              f"{r['transition_from_images_step_s'] * 1000:.0f} ms, from cached posteriors "
              f"{r['transition_from_cache_step_s'] * 1000:.0f} ms "
              f"({r['transition_from_images_step_s'] / r['transition_from_cache_step_s']:.2f}x faster)")
        print(f"  with the transition's dense matrices built at every rollout step: joint "
              f"{r['joint_dense_per_step_step_s'] * 1000:.0f} ms, from cached posteriors "
              f"{r['transition_from_cache_dense_per_step_step_s'] * 1000:.0f} ms (built once per training step: "
              f"{r['joint_dense_per_step_step_s'] / r['joint_step_s']:.2f}x and "
              f"{r['transition_from_cache_dense_per_step_step_s'] / r['transition_from_cache_step_s']:.2f}x faster)")
        print(f"  its epochs on 5,000 actions ({r['steps_per_epoch']} steps each): "
              f"{r['schedule_s_transition_from_cache'] / 60:.1f} min "
              f"({r['schedule_s_transition_from_images'] / 60:.1f} min with the transition-only steps from the images)")
    if args.what == "rollout":
        r = bench.bench_rollout(batch=args.batch or 256, steps=args.steps or 30, big_batch=args.big_batch,
                                cmaes_generation=not args.no_cmaes)
        print(f"dream rollout, conv model, {r['flops_per_transition'] / 1e6:.1f} MFLOP per transition; large float32 "
              f"matmul here: {r['matmul_flops_per_s'] / 1e9:.0f} GFLOP/s")
        for name in ("", "_big"):
            print(f"  batch {r['batch' + name]:>5} x {r['steps']} steps: {r['transitions_per_s' + name]:,.0f} "
                  f"transitions/s = {100 * r['roofline_fraction' + name]:.0f}% of the matmul roofline")
        if "all_devices_speedup" in r:
            print(f"  batch {r['batch_big']:>5} split over all {r['devices']} local devices: "
                  f"{r['transitions_per_s_big_all_devices']:,.0f} transitions/s ({r['all_devices_speedup']:.2f}x one device)")
        if "cmaes_generation_s" in r:
            p, t, h = r["cmaes_shape"]
            print(f"  one CMA-ES generation ({p} x {t} x {h}): {r['cmaes_generation_s']:.1f} s")
    if args.what == "sweep":
        r = bench.bench_sweep(points=args.points, seeds=args.seeds, updates=args.steps or 5, algo=args.algo)
        print(f"{r['algo']} sweep on the paper's model, {r['updates']} updates of {r['batch']} dreams x "
              f"{r['horizon']} steps per chunk, member-updates/s (x one member alone):")
        print(f"  one member alone: {r['alone_member_updates_per_s']:.2f}")
        for form, text in (("points_vmap", f"{r['points']} grid points vmapped (learn --sweep)"),
                           ("points_map", f"{r['points']} grid points one after another (lax.map)"),
                           ("seeds_map", f"{r['seeds']} seeds one after another (learn --seeds)"),
                           ("seeds_vmap", f"{r['seeds']} seeds vmapped")):
            print(f"  {text}: {r[form + '_member_updates_per_s']:.2f} ({r[form + '_speedup']:.2f}x)")
    if args.json:
        data.write_json(args.json, r)


def _recipe_argument(p: argparse.ArgumentParser, default: str) -> None:
    from dreamjax import recipes

    p.add_argument("--recipe", choices=list(recipes.RECIPES),
                   help=f"named settings (python -m dreamjax recipes; {default})")


def _run_arguments(p: argparse.ArgumentParser, example: str) -> None:
    """--set, --resume and --quiet, shared by the stages that write a run folder."""
    p.add_argument("--set", dest="overrides", nargs="*", default=[], metavar="FIELD=VALUE",
                   help=f"config overrides, e.g. {example}")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run from its last checkpoint")
    p.add_argument("--quiet", action="store_true")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m dreamjax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="stage", required=True, metavar="<stage>")

    p = sub.add_parser("collect", help="record random-action episodes in the PyBullet office",
                       description="Record random-action episodes in the PyBullet office (paper Section 6.1).")
    p.add_argument("--out", required=True, help="recording folder, e.g. data/office")
    p.add_argument("--episodes", type=int, help="episodes to record (approach: 250; paper: 400)")
    p.add_argument("--steps", type=int, help="actions per episode (approach: 20; paper: 100)")
    p.add_argument("--seed", type=int, help="default 0")
    p.add_argument("--image-size", type=int, help="frame side in pixels (default 64; 32, 128, 256 ...)")
    p.add_argument("--targets", type=_targets, default=None,
                   help="comma-separated target names or URDF paths (default: the seven seen targets); "
                        "'unseen' and 'unseen-wide' (40 random objects) name sets never recorded")
    p.add_argument("--obstacle", action="store_true", help="a standing pipe between robot and target (Table VIII)")
    p.add_argument("--obstacle-share", type=float,
                   help="with the pipe: the share of episodes that have it, in [0, 1] (default 1)")
    p.add_argument("--actuation-noise", type=float, help="relative actuation noise (default 0: off)")
    p.add_argument("--near-fraction", type=float,
                   help="fraction of episodes that start near the target, for goal examples (approach: 0.2; paper: 0.8)")
    p.add_argument("--far-fraction", type=float,
                   help="fraction of episodes that start --far-gap from the target, facing it (approach: 0.5; paper: 0)")
    p.add_argument("--far-gap", type=_gap,
                   help="LO,HI: the far starts' gap between robot and target edges in metres (default 0.5,3)")
    p.add_argument("--smooth", type=float, help="correlation of successive random actions in [0, 1) (default 0)")
    p.add_argument("--straight-fraction", type=float,
                   help="share of steps in runs of near-straight driving, in [0, 1) (approach: 0.4; paper: 0, uniform)")
    p.add_argument("--straight-run", type=float, help="mean length of a straight run in steps (default 5)")
    p.add_argument("--segmentation", action=argparse.BooleanOptionalAction, default=None,
                   help="also record per-pixel class masks (room/furniture/target/obstacle), for the target-weighted "
                        "reconstruction and the occupancy baseline (approach: on; paper: off)")
    p.add_argument("--policy", help="a second round: an exported policy (.npz, `dreamjax export`) drives the "
                                    "episodes from the same starts, in one process")
    p.add_argument("--policy-share", type=float,
                   help="with --policy: the probability of the policy's action at each step, else the random one "
                        "(default 0.7)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: one per core)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _recipe_argument(p, "default: approach; the options above replace its fields")
    p.set_defaults(func=cmd_collect)

    p = sub.add_parser("merge", help="one recording from several (a second round beside the first)",
                       description="Write a new recording holding every episode of the given ones, in order.")
    p.add_argument("recordings", nargs="+", help="recording folders, e.g. data/round1 data/round2")
    p.add_argument("--out", required=True, help="the new recording folder")
    p.set_defaults(func=cmd_merge)

    p = sub.add_parser("import-recording", help="import a real robot's video/frames + CSVs",
                       description="Turn a robot's own recording into a dreamjax recording (one episode).")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--video", help="video file readable by OpenCV")
    src.add_argument("--frames", help="folder of image files, in natural name order (frame_2 before frame_10)")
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

    p = sub.add_parser("train-model", help="train the dreaming model (VAE + transition + goal detector)",
                       description="Train the dreaming model on a recording (paper Section 4, Appendix A).")
    p.add_argument("--data", help="recording folder")
    p.add_argument("--out", required=True, help="run folder, e.g. runs/conv")
    _run_arguments(p, "model.variant=linear train.epochs=20 train.batch=64 seed=1")
    _recipe_argument(p, "default: approach; --set applies on top")
    p.set_defaults(func=cmd_train_model)

    p = sub.add_parser("evaluate-model", help="D1, D2, reconstruction error, goal precision/recall",
                       description="Model metrics on held-out pairs (paper Eq. 5, Table II).")
    p.add_argument("--model", required=True, help="train-model run folder")
    p.add_argument("--data", help="recording (default: the run's own; then its validation episodes are used)")
    p.add_argument("--json", help="also write the metrics to this JSON file")
    p.add_argument("--plans", metavar="DATA", help="also dream the constant-forward and the oracle "
                   "turn-then-drive approach plans from this recording's starts (poses needed, e.g. "
                   "data/office_eval) and compare their dreamed returns")
    p.add_argument("--smoothness", type=int, default=0, metavar="STARTS",
                   help="also make small moves (1-20 cm, 1-20 degrees) from STARTS poses in the PyBullet office and "
                        "print how far each moves the state and how well f predicts it")
    p.add_argument("--plans-picture", metavar="PNG", help="with --plans: draw, for the starts whose target lies "
                   "furthest aside, the dream of turning toward the target and of turning away, each above the "
                   "real views along the plan")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_evaluate_model)

    p = sub.add_parser("dream", help="draw dreams: random starts, real vs dreamed, TSD decoders",
                       description="Pictures of the dreaming model (paper Figs. 3, 4, 7).")
    p.add_argument("--model", required=True, help="train-model run folder")
    p.add_argument("--out", required=True, help="picture file, e.g. dreams.png")
    p.add_argument("--data", help="recording for the real trajectory (default: the run's own)")
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--rows", type=int, default=3, help="dreams from random starts")
    p.add_argument("--episode", type=int, help="the real episode drawn above its dream (default: a random one, "
                   "preferring those that start with the target in view)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_dream)

    p = sub.add_parser("learn", help="learn a policy in the dream (REINFORCE, actor-critic, CMA-ES, MPC, constant)",
                       description="Learn a policy entirely inside a trained dreaming model (paper Section 5, 6.3).")
    p.add_argument("--model", help="train-model run folder, e.g. runs/conv")
    p.add_argument("--algo", choices=["reinforce", "actor-critic", "cmaes", "mpc", "constant"])
    p.add_argument("--task", choices=["approach", "avoid"])
    p.add_argument("--starts", choices=["random", "real", "combined"], help="dream start states (default combined)")
    p.add_argument("--out", required=True, help="policy run folder, e.g. runs/conv-ac")
    p.add_argument("--seeds", help="seeds learned in one compiled program, one after another, into OUT/seed_N "
                   "(one policy run folder each), e.g. 0,1,2 or 0:4")
    p.add_argument("--sweep", action="append", metavar="FIELD=V1,V2,...",
                   help="values of a numeric learner field (rl.lr, rl.gamma, rl.lam, init_std, cmaes.std_init and the "
                   "reward weights) learned vmapped in the same compiled program, into OUT/FIELD=V/seed_N; several "
                   "--sweep make a grid; with --seeds, for every seed")
    _run_arguments(p, "rl.iterations=2000 rl.lr=0.01 cmaes.population=128 seed=1")
    _recipe_argument(p, "default: the model's; --algo, --task, --starts and --set apply on top")
    p.set_defaults(func=cmd_learn)

    p = sub.add_parser("evaluate", help="evaluate a policy offline (dead reckoning) or online (closed loop)",
                       description="Evaluate a learned policy (paper Section 6.4): offline from recorded frames with "
                                   "dead reckoning, or online in the PyBullet office.")
    p.add_argument("--policy", required=True, help="learn run folder, e.g. runs/conv-ac")
    p.add_argument("--mode", choices=["offline", "online"], default="offline")
    p.add_argument("--trials", type=int, help="trials (default: the recipe's, 500 offline and 100 online)")
    p.add_argument("--model", help="its train-model run folder, where it is not where the policy expects it "
                                   "(checked by content against the one it was learned in)")
    _recipe_argument(p, "default: the policy's")
    p.add_argument("--data", help="offline: recording with poses (default: the model's validation episodes)")
    p.add_argument("--targets", type=_targets, default=None,
                   help="online: 'seen' (default), 'unseen', 'unseen-wide' (40 more random objects), or "
                        "comma-separated names / URDF paths")
    p.add_argument("--obstacle", action="store_true", help="online: the obstacle world (Table VIII)")
    p.add_argument("--export", help="online: act through this exported policy.npz (dreamjax.robot, numpy) "
                                    "instead of the JAX model")
    p.add_argument("--precision", choices=["float32", "float64"], default="float32",
                   help="online: compute the policy in float32 (as trained) or float64 (to compare the JAX and "
                        "export loops trial for trial; float32 loops part ways through round-off)")
    p.add_argument("--dream-replay", action="store_true",
                   help="online: also act in the dream along each trial's path (open loop from its first frame "
                        "under its actions) and report how differently the policy acts there")
    p.add_argument("--stop", type=float, metavar="D",
                   help="approach: stop only where the target head puts the target within D m, in place of the "
                        "policy's stop rule (its `stop`, else its `reach`), to try a stop rule without learning again")
    p.add_argument("--seed", type=int, default=0, help="the trials' seed (the JSON's seed; policy_seed is the "
                   "policy's learn seed)")
    p.add_argument("--json", help="result file (default: <policy>/eval_<mode>_<task>_<tag>.json)")
    p.add_argument("--plot", help="top-down trajectory picture (default: beside the JSON, .png)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("export", help="export a policy as numpy weights for the robot (policy.npz + policy.json)",
                       description="Export the encoder (mean path), the actor and the goal detector as float32 "
                                   "numpy arrays for dreamjax.robot.")
    p.add_argument("--policy", required=True, help="learn run folder, e.g. runs/conv-ac")
    p.add_argument("--model", help="its train-model run folder, where it is not where the policy expects it "
                                   "(checked by content against the one it was learned in)")
    p.add_argument("--out", required=True, help="weights file, e.g. policy.npz (the .json goes beside it)")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("quickstart", help="the main job: record, train, learn, evaluate, export, drive the robot",
                       description="Every stage once with one recipe: record 5,000 random actions in the office, train "
                                   "the dreaming model, learn an approach policy in the dream, evaluate it offline and "
                                   "online against constant forward, export it and drive it through dreamjax.robot.")
    p.add_argument("--out", default="runs/quickstart", help="folder for every stage's output (default runs/quickstart)")
    p.add_argument("--seed", type=int, default=0, help="seeds the recordings, the model, the learner and the trials")
    _recipe_argument(p, "default: quick")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_quickstart)

    p = sub.add_parser("recipes", help="list the named recipes and the fields in which each differs from the paper",
                       description="The recipes every stage takes with --recipe NAME (dreamjax/recipes.py).")
    p.set_defaults(func=cmd_recipes)

    p = sub.add_parser("bench", help="benchmarks (ratios measured side by side in one run)",
                       description="Benchmarks; each compares forms measured in the same process.")
    p.add_argument("what", choices=["train-model", "train-recipe", "rollout", "sweep"])
    p.add_argument("--points", type=int, default=4, help="sweep: grid points (learning rates) of one seed")
    p.add_argument("--seeds", type=int, default=2, help="sweep: seeds")
    p.add_argument("--algo", default="actor-critic", choices=["reinforce", "actor-critic", "cmaes"],
                   help="sweep: the learner")
    p.add_argument("--recipe", help="train-recipe: the recipe whose steps to time (approach)")
    p.add_argument("--batch", type=int, help="train-model: 64; rollout: 256 trajectories")
    p.add_argument("--steps", type=int, help="train-model: timed steps (5); rollout: horizon (30); sweep: updates "
                   "per chunk (5)")
    p.add_argument("--big-batch", type=int, default=4096, help="rollout: the second, large batch")
    p.add_argument("--no-cmaes", action="store_true", help="rollout: skip timing a CMA-ES generation")
    p.add_argument("--variant", default="conv")
    p.add_argument("--no-plain", action="store_true", help="skip the (slow) plain lax.conv measurement")
    p.add_argument("--no-malloc", action="store_true", help="train-model: skip timing glibc's malloc defaults")
    p.add_argument("--json", help="write the numbers to this JSON file")
    p.set_defaults(func=cmd_bench)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from dreamjax import memory

    memory.keep_freed_memory()  # before JAX starts its threads
    from dreamjax.data import RecordingError
    from dreamjax.errors import StageError

    try:
        args.func(args)
    except (RecordingError, StageError, ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: finished work is saved; rerun the same command to continue", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
