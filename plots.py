"""Everything that draws: a line plot on a cv2 canvas, a simulated episode's video frames and torque
plot (the paper's Fig. 4), and the training-time diagnostics of the two-expert fusions (ours.py,
moe.py): is the torque expert switched off?

Nothing here is needed to train or run a policy; the method files import it only to draw.
"""
import math
from pathlib import Path

import cv2
import numpy as np
import torch

from common import atomic_write


# ======================================================================================
# A line plot on a white cv2 canvas (RGB): the torque plot and video panel below, benchmark's figures
# ======================================================================================

class LinePlot:
    """Data (x, y) inside a box of the canvas; margins = (left, top, right, bottom) in pixels. Given a
    canvas (an image width x height), it draws on that instead of a new white one: panels side by side."""

    def __init__(self, width, height, margins, x_range, y_range, canvas=None):
        self.img = np.full((height, width, 3), 255, np.uint8) if canvas is None else canvas
        self.left, self.top = margins[0], margins[1]
        self.right, self.bottom = width - margins[2], height - margins[3]  # the box's far edges
        (self.x0, self.x1), (self.y0, self.y1) = x_range, y_range

    def px(self, x):
        return int(self.left + (x - self.x0) / max(self.x1 - self.x0, 1e-9) * (self.right - self.left))

    def py(self, y):
        return int(self.top + (self.y1 - y) / (self.y1 - self.y0) * (self.bottom - self.top))

    def shade(self, xs, mask, colour):
        """Shade the box from xs[k] to xs[k + 1] wherever mask[k] holds (contact phases)."""
        for k, on in enumerate(mask):
            if on:
                self.img[self.top:self.bottom, self.px(xs[k]):self.px(xs[min(k + 1, len(xs) - 1)]) + 1] = colour

    def hline(self, y, colour):
        cv2.line(self.img, (self.left, self.py(y)), (self.right, self.py(y)), colour, 1)

    def line(self, xs, ys, colour, thickness=2):
        points = np.array([(self.px(x), self.py(y)) for x, y in zip(xs, ys)], np.int32)
        if len(points) > 1:
            cv2.polylines(self.img, [points], False, colour, thickness, cv2.LINE_AA)

    def text(self, text, at, scale=0.4, colour=(0, 0, 0), thickness=1):
        cv2.putText(self.img, text, at, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, thickness, cv2.LINE_AA)

    def frame(self):
        cv2.rectangle(self.img, (self.left, self.top), (self.right, self.bottom), (0, 0, 0), 1)

    def save(self, path):
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(path), cv2.cvtColor(self.img, cv2.COLOR_RGB2BGR)):
            raise RuntimeError(f"could not write {path}")


# ======================================================================================
# Watching a two-expert fusion train (ours.py, moe.py): is the torque expert switched off?
# ======================================================================================

@torch.no_grad()
def fusion_stats(policy, batch, contact_threshold, seed=0):
    """On the batch's phi = 1 windows (phi from the current torque sample and contact_threshold):
    the mean w_torque, and the noise MSE of each expert alone and of the blend; plus the mean
    w_torque over every window. Draws its noise from its own generator, so training's random
    stream is untouched. NaN where the batch has no phi = 1 window, and everywhere but w_torque_all
    when contact_threshold is None (recorded data, no threshold given)."""
    cond, shown = policy.encode(batch)
    actions = policy.normalizer.normalize("action", batch["action"])
    generator = torch.Generator(device=actions.device).manual_seed(seed)
    noise = torch.randn(actions.shape, generator=generator, device=actions.device)
    t = torch.randint(0, policy.noise_scheduler.num_train_timesteps, (actions.shape[0],), generator=generator,
                      device=actions.device)
    noisy = policy.noise_scheduler.add_noise(actions, noise, t)
    peak = batch["torque"][:, -1, -1].abs().amax(dim=-1)  # (B,) max_j |tau_j| at the window's current step
    phi = peak > contact_threshold if contact_threshold is not None else torch.zeros_like(peak, dtype=torch.bool)
    mse = lambda eps: ((eps - noise) ** 2).mean(dim=(1, 2))[phi].mean().item() if phi.any() else float("nan")  # noqa: E731
    w_torque = shown["w_torque"]
    return dict(phi_windows=phi.float().mean().item(), w_torque_all=w_torque.mean().item(),
                w_torque=w_torque[phi].mean().item() if phi.any() else float("nan"),
                mse_vision=mse(policy.noise_pred_net_vision(noisy, t, cond["vision"])),
                mse_torque=mse(policy.noise_pred_net_torque(noisy, t, cond["torque"])),
                mse_blend=mse(policy.predict_noise(noisy, t, cond)))


def plot_fusion(curves, path, title):
    """The fusion_stats curves against the training step, on a log scale: w_torque on phi = 1
    windows, and the noise MSE of each expert and of the blend there."""
    series = [("w_torque (phi = 1)", "w_torque", (214, 39, 40)), ("MSE vision expert", "mse_vision", (31, 119, 180)),
              ("MSE torque expert", "mse_torque", (255, 127, 14)), ("MSE blend", "mse_blend", (44, 160, 44))]
    steps = [c["step"] for c in curves]
    logs = {key: [math.log10(max(c[key], 1e-7)) if c[key] == c[key] else None for c in curves] for _, key, _ in series}
    known = [v for values in logs.values() for v in values if v is not None] or [0.0]
    low, high = math.floor(min(known)), math.ceil(max(known)) + (math.ceil(max(known)) == math.floor(min(known)))
    plot = LinePlot(900, 380, (70, 40, 180, 45), (0, max(steps[-1], 1)), (low, high))
    for exponent in range(low, high + 1):
        plot.hline(exponent, (225, 225, 225))
        plot.text(f"1e{exponent}", (20, plot.py(exponent) + 4))
    for k, (label, key, colour) in enumerate(series):
        points = [(s, v) for s, v in zip(steps, logs[key]) if v is not None]
        plot.line([s for s, _ in points], [v for _, v in points], colour)
        cv2.line(plot.img, (plot.right + 12, 60 + 20 * k), (plot.right + 32, 60 + 20 * k), colour, 3)
        plot.text(label, (plot.right + 38, 64 + 20 * k))
    plot.frame()
    plot.text(title, (70, 25), 0.5)
    plot.text(f"training step (0-{steps[-1]})", (380, 370), 0.45)
    plot.save(path)


# ======================================================================================
# Looking at a simulated episode: video frames, the torque plot (the paper's Fig. 4)
# ======================================================================================
JOINT_COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
                 (140, 86, 75), (227, 119, 194)]  # RGB


def draw_frame(obs, info, shown, record, scale=4, trace_steps=150):
    """Both cameras side by side, the torque trace below, the shown values written on top."""
    cams = [cv2.resize(obs[k], None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
            for k in ("agentview_image", "wrist_image")]
    top = np.concatenate(cams, axis=1)
    torques = np.array([t[-1] for t in record["torque"]][-trace_steps:]).reshape(-1, 7)
    contact = record["contact"][-trace_steps:]
    limit = max(5.0, float(np.abs(torques).max()) if len(torques) else 5.0)
    panel = LinePlot(top.shape[1], 120, (0, 4, 1, 4), (0, max(trace_steps - 1, 1)), (-limit, limit))
    steps = np.arange(len(contact))
    panel.shade(steps, contact, (255, 225, 190))
    panel.hline(0.0, (180, 180, 180))
    for j in range(7):
        panel.line(steps, torques[:, j], JOINT_COLOURS[j], thickness=1)
    panel.text(f"tau_ext_hat (+-{limit:.0f} Nm), shaded: contact", (4, 12), 0.35, (60, 60, 60))
    frame = np.concatenate([top, panel.img], axis=0)
    text = f"step {info['steps']}  {info['outcome']}  " + "  ".join(f"{k}={v:.2f}" for k, v in shown.items())
    cv2.putText(frame, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 2, cv2.LINE_AA)
    cv2.putText(frame, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return frame


def write_video(path, frames, fps):
    h, w = frames[0].shape[:2]
    with atomic_write(path, suffix=".tmp.mp4") as tmp:  # OpenCV picks the container by the name's ending
        writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
        if not writer.isOpened():
            raise RuntimeError(f"OpenCV could not open a video writer for {path}")
        for f in frames:
            writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
        writer.release()


def plot_torque(torque, contact, path, title, hz):
    """The external torque of one episode (one row a step at `hz`) against time, contact phases shaded (Fig. 4)."""
    W, H, left, right, top, bottom = 900, 420, 60, 110, 36, 44
    t = np.arange(len(torque)) / hz
    lim = math.ceil(max(1.0, float(np.abs(torque).max())))
    plot = LinePlot(W, H, (left, top, right, bottom), (0.0, t[-1]), (-lim, lim))
    plot.shade(t, contact, (255, 225, 190))
    for v in np.linspace(-lim, lim, 5):
        plot.hline(v, (225, 225, 225))
        plot.text(f"{v:.1f}", (8, plot.py(v) + 4))
    for s in range(0, int(t[-1]) + 1):
        plot.text(f"{s}", (plot.px(s) - 4, H - bottom + 16))
    for j in range(7):
        plot.line(t, torque[:, j], JOINT_COLOURS[j])
        cv2.line(plot.img, (W - right + 12, top + 14 + 18 * j), (W - right + 32, top + 14 + 18 * j), JOINT_COLOURS[j], 3)
        plot.text(f"joint {j + 1}", (W - right + 38, top + 18 + 18 * j))
    plot.img[top + 14 + 18 * 7 - 6:top + 14 + 18 * 7 + 6, W - right + 12:W - right + 32] = (255, 225, 190)
    plot.text("contact", (W - right + 38, top + 18 + 18 * 7))
    plot.frame()
    plot.text(title, (left, 22), 0.55)
    plot.text("time (s)", (W // 2 - 30, H - 8), 0.45)
    plot.text("Nm", (8, top - 8), 0.45)
    plot.save(path)
