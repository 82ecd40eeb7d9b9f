"""Regenerate this sample "real robot" recording from the PyBullet office.

    python data/sample_robot/make_sample.py

Writes 7 JPEG frames at 80x60 (a 4:3 robot camera, as OpenCV would save them, BGR
on disk) and the CSVs that ``python -m dreamjax import-recording`` reads.
"""

import csv
import os

import cv2
import numpy as np

from dreamjax.world.office import OfficeWorld

HERE = os.path.dirname(os.path.abspath(__file__))
ACTIONS = [(-10.0, 15.0, 5.0), (0.0, 20.0, 0.0), (5.0, 12.0, -5.0), (0.0, 18.0, 0.0), (-5.0, 10.0, 0.0),
           (0.0, 8.0, 0.0)]

if __name__ == "__main__":
    os.makedirs(os.path.join(HERE, "frames"), exist_ok=True)
    with OfficeWorld(64, targets=("soccerball",)) as world:
        obs = world.reset(np.random.default_rng(3), near=True)
        frames, poses, goal = [world.render(80, 60)], [obs.pose], [obs.goal]
        for a in ACTIONS:
            obs = world.step(a)
            frames.append(world.render(80, 60))
            poses.append(obs.pose)
            goal.append(obs.goal)
    for i, f in enumerate(frames):
        cv2.imwrite(os.path.join(HERE, "frames", f"frame_{i:03d}.jpg"), f[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 80])
    with open(os.path.join(HERE, "actions.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["d_alpha_deg", "d_v_cm", "d_omega_deg"])
        w.writerows(ACTIONS)
    with open(os.path.join(HERE, "poses.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["x_m", "y_m", "theta_rad"])
        w.writerows([[f"{v:.4f}" for v in p] for p in poses])
    with open(os.path.join(HERE, "goal.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["goal"])
        w.writerows([[int(g)] for g in goal])
