"""The wrist F/T signal against its contact transients, from recorded scripted episodes.

    ./pnr py -m benchmarks.bench_ft --episodes 20 --variation none --out runs/bench_ft/after.json
    ./pnr py -m benchmarks.bench_ft --plot runs/bench_ft/before.json runs/bench_ft/after.json \\
        --png docs/ft_before_after.png

Records episodes with `recorder collect` (lockstep, no cameras: cameras do not change
the physics) and cuts each by sim truth, which the robot never sees:
- free motion: the empty gripper moving, before any robot part touches anything;
- carry: the bottle held and touching nothing else (|F| ripple around its median);
- press transient: peak |F| while the held bottle touches the table before Press;
- place transient: peak |F - F_carry| while the held bottle touches the table after Press.
The goal (issue 16): free-motion |F| RMS under 1 N while the press stays above 20 N.

It also checks that the demonstrator's release follows the contact, not a height:
the release (the first finger-opening command after Press) against the load transfer
(the held bottle's first touch of the table after Press, by truth), and the tool's
height at release (less half the bottle's height) against the true table height (store
variation moves it +-15 mm).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from recorder.align import load_episode
from services.stages.signals import RobotKinematics
from sim_robot.judge import StageJudge
from sim_robot.model.bottles import KINDS
from sim_robot.model.world import TABLE_EDGE_X

ROBOT = {"finger_left", "finger_right", "robot"}


def _truth_index(ep, stamps: np.ndarray) -> np.ndarray:
    return np.maximum(ep.truth.zoh(stamps), 0)


def _held(truth) -> bool:
    f = {"finger_left": 0.0, "finger_right": 0.0}
    for c in truth.contacts:
        if "bottle_0" in (c.a, c.b):
            other = c.b if c.a == "bottle_0" else c.a
            if other in f:
                f[other] += c.normal_force
    return all(v > 1.0 for v in f.values())


def _touches(truth, a: str, b: str) -> bool:
    return any({c.a, c.b} == {a, b} and c.normal_force > 0 for c in truth.contacts)


def _over_table(truth) -> bool:
    """The target is over the table top, well past its front edge (the place spot)."""
    edge = truth.scene.table_edge_x if truth.scene is not None else TABLE_EDGE_X
    target = truth.pose()
    return target.position[0] > edge + 0.05


def _robot_contact(truth) -> bool:
    return any((c.a in ROBOT) != (c.b in ROBOT) for c in truth.contacts)


def analyse(path: Path) -> dict:
    ep = load_episode(path)
    judge = StageJudge()
    for tr in ep.truth.values:
        judge.update(tr)
    t0 = int(ep.truth.stamps[0])
    stamps = ep.wrench.stamps
    t = (stamps - t0) / 1e9
    f = np.array([w.force for w in ep.wrench.values])
    tq = np.array([w.torque for w in ep.wrench.values])
    ti = _truth_index(ep, stamps)
    truths = ep.truth.values
    press_t = judge.result.stages["press"]
    free, carry, press, place = [], [], [], []
    touched = carried = False  # carried: lifted clear of the edge after the press
    for k, tr in enumerate(truths[i] for i in ti):
        touched = touched or _robot_contact(tr)
        if t[k] < 0.3:
            continue
        if not touched:
            free.append(k)
            continue
        held = _held(tr)
        on_table = _touches(tr, "bottle_0", "table")
        others = [c for c in tr.contacts if "bottle_0" in (c.a, c.b) and not ({c.a, c.b} & ROBOT)]
        after_press = press_t is not None and t[k] > press_t
        if held and not others:
            carry.append(k)
            carried = carried or after_press
        elif held and on_table and not after_press:
            press.append(k)
        elif held and on_table and carried and _over_table(tr):  # not a brush of the edge
            place.append(k)
    fn = np.linalg.norm(f, axis=1)
    out = {
        "file": path.name,
        "outcome": ep.metadata.get("outcome"),
        "success": judge.result.success,
        "free_rms_n": float(np.sqrt(np.mean(fn[free] ** 2))) if free else None,
        "free_peak_n": float(fn[free].max()) if free else None,
        "free_ty_rms_nm": float(np.sqrt(np.mean(tq[free, 1] ** 2))) if free else None,
        "carry_ripple_n": float(np.sqrt(np.mean((fn[carry] - np.median(fn[carry])) ** 2)))
        if carry
        else None,
        "press_peak_n": float(fn[press].max()) if press else None,
        "press_ty_peak_nm": float(np.abs(tq[press, 1]).max()) if press else None,
        "place_peak_n": None,
        "trace": {"t": t.tolist(), "f": f.tolist(), "ty": tq[:, 1].tolist()},
    }
    if place:
        before = [k for k in carry if k < place[0] and t[k] > t[place[0]] - 1.0]
        ref = np.median(f[before], axis=0) if before else f[place[0] - 1]
        out["place_peak_n"] = float(np.linalg.norm(f[place] - ref, axis=1).max())
        out.update(release(ep, t0, t[place[0]], press_t))
    return out


def release(ep, t0: int, transfer_t: float, press_t: float) -> dict:
    """When and where the hand opened after Press, against the load transfer."""
    ct = (ep.commands.stamps - t0) / 1e9
    fingers = np.array([c.position[8] for c in ep.commands.values])
    after = np.nonzero(ct > press_t)[0]
    if not len(after):
        return {}
    squeezed = fingers[after[0]]
    opening = [k for k in after if fingers[k] > squeezed + 0.002]
    if not opening:
        return {}
    k = opening[0]
    js = ep.joints.values[max(0, int(ep.joints.zoh(ep.commands.stamps[k : k + 1])[0]))]
    tool_z = float(RobotKinematics().update(np.asarray(js.position))[0][2])
    scene = next((tr.scene for tr in ep.truth.values if tr.scene is not None), None)
    kind = KINDS[ep.truth.values[0].pose().kind]
    return {
        "release_lag_s": float(ct[k] - transfer_t),
        "release_tool_z": tool_z,
        # where the hand would be, holding a bottle of that kind at its middle, over the
        # table: what moves with the table when the release waits on the contact
        "release_tool_z_less_half_height": tool_z - kind.height / 2,
        "table_z": scene.table_z if scene else None,
    }


def summarize(rows: list[dict]) -> dict:
    keys = (
        "free_rms_n",
        "free_peak_n",
        "free_ty_rms_nm",
        "carry_ripple_n",
        "press_peak_n",
        "press_ty_peak_nm",
        "place_peak_n",
    )
    out = {}
    for k in keys:
        v = [r[k] for r in rows if r[k] is not None]
        out[k] = {"median": float(np.median(v)), "min": min(v), "max": max(v)} if v else None
    out["episodes"] = len(rows)
    out["successful"] = sum(r["success"] for r in rows)
    lag = [r["release_lag_s"] for r in rows if r.get("release_lag_s") is not None]
    if lag:
        out["release_lag_s"] = {
            "median": float(np.median(lag)),
            "p10": float(np.percentile(lag, 10)),
            "p90": float(np.percentile(lag, 90)),
        }
    pts = [
        (r["table_z"], r["release_tool_z_less_half_height"])
        for r in rows
        if r.get("table_z") is not None
    ]
    if len(pts) >= 3 and np.ptp([p[0] for p in pts]) > 1e-3:
        x, y = np.array(pts).T
        slope = float(np.polyfit(x, y, 1)[0])
        out["release_height_vs_table"] = {
            "slope": slope,
            "corr": float(np.corrcoef(x, y)[0, 1]),
            "table_range_mm": float(np.ptp(x) * 1e3),
        }
    return out


def plot(before: dict, after: dict, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True, sharey=True)
    for ax, (name, doc) in zip(axes, (("before", before), ("after", after)), strict=True):
        row = next(r for r in doc["rows"] if r["success"])
        tr = row["trace"]
        f = np.array(tr["f"])
        ax.plot(tr["t"], f[:, 0], lw=0.7, label="Fx")
        ax.plot(tr["t"], f[:, 2], lw=0.7, label="Fz")
        ax.plot(tr["t"], np.linalg.norm(f, axis=1), lw=0.9, color="k", label="|F|")
        s = doc["summary"]
        ax.set_title(
            f"{name}: free-motion |F| RMS {s['free_rms_n']['median']:.2f} N, "
            f"press peak {s['press_peak_n']['median']:.0f} N (medians of "
            f"{s['episodes']} episodes; trace: {row['file']})",
            fontsize=9,
        )
        ax.set_ylabel("force [N]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper left", ncol=3, fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--split", default="trained")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variation", default="store", help="store or none (nominal scenes)")
    ap.add_argument("--out", type=Path, help="JSON with per-episode figures and traces")
    ap.add_argument("--files", type=Path, nargs="*", help="analyse these MCAPs instead")
    ap.add_argument("--plot", type=Path, nargs=2, metavar=("BEFORE", "AFTER"))
    ap.add_argument("--png", type=Path, default=Path("docs/ft_before_after.png"))
    args = ap.parse_args()
    if args.plot:
        before, after = (json.loads(p.read_text()) for p in args.plot)
        plot(before, after, args.png)
        print(f"wrote {args.png}")
        return
    files = args.files
    if not files:
        from recorder.collect import collect

        tmp = Path(tempfile.mkdtemp(prefix="bench_ft_"))
        results = collect(
            args.episodes, args.split, tmp, seed=args.seed, cameras=False, variation=args.variation
        )
        files = [Path(r.file) for r in results if r.file]
    rows = [analyse(p) for p in files]
    summary = summarize(rows)
    for r in rows:
        print({k: v for k, v in r.items() if k != "trace"})
    print(json.dumps(summary, indent=1))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"summary": summary, "rows": rows}))


if __name__ == "__main__":
    main()
