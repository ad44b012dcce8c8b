"""Probe Gymnasium's LunarLanderContinuous-v3 (Box2D) the same way `lunar_probe.rs` probes dojo's.

    python envs/examples/lunar_probe.py [experiment ...]

Each experiment prints lines `<experiment> <key> <value> ...` with the same keys as the Rust
example, so the two outputs can be compared side by side (`diff`, `paste`). Velocities are in
m/s and rad/s, converted from the observation (vx = s2 * 5, vy = s3 * 7.5, omega = s5 * 2.5);
altitudes in m above the touchdown height (alt = s1 * H / 2).
"""

import math
import sys

import gymnasium as gym
import numpy as np

W, H, FPS = 20.0, 400 / 30, 50.0
VX, VY, OM, ALT, XM = 5.0, 7.5, 2.5, H / 2, W / 2


def shaping(s):
    return (
        -100 * math.sqrt(s[0] ** 2 + s[1] ** 2)
        - 100 * math.sqrt(s[2] ** 2 + s[3] ** 2)
        - 100 * abs(s[4])
        + 10 * s[6]
        + 10 * s[7]
    )


def heuristic(s):
    angle_targ = min(max(s[0] * 0.5 + s[2], -0.4), 0.4)
    hover_targ = 0.55 * abs(s[0])
    angle_todo = (angle_targ - s[4]) * 0.5 - s[5]
    hover_todo = (hover_targ - s[1]) * 0.5 - s[3] * 0.5
    if s[6] or s[7]:
        angle_todo = 0.0
        hover_todo = -s[3] * 0.5
    return np.clip([hover_todo * 20 - 1, -angle_todo * 20], -1, 1)


def attitude(s, vx_target=0.0, x_gain=0.5):
    """Side engine: the heuristic's attitude loop, steering towards x = 0 or a set drift."""
    angle_targ = min(max(s[0] * x_gain + s[2] - vx_target / VX, -0.4), 0.4)
    angle_todo = (angle_targ - s[4]) * 0.5 - s[5]
    return float(np.clip(-angle_todo * 20, -1, 1))


def descend(s, v_touch, vx_target=0.0):
    """Fall fast, then hold a descent speed of v_touch m/s over the last metre."""
    alt = s[1] * ALT
    vt = -min(v_touch + 1.5 * max(alt - 1.0, 0.0), 6.0)
    a0 = float(np.clip(40 * (vt / VY - s[3]) - 1, -1, 1))
    return np.array([a0, attitude(s, vx_target, 0.0 if vx_target else 0.5)])


def hover(s, alt_target):
    a0 = float(np.clip(20 * (0.5 * (alt_target / ALT - s[1]) - 0.5 * s[3]) - 1, -1, 1))
    return np.array([a0, attitude(s)])


def make():
    return gym.make("LunarLander-v3", continuous=True)


def fuel_of(s_prev, s, r):
    return -(r - (shaping(s) - shaping(s_prev)))


def exp_constants(env):
    e = env.unwrapped
    env.reset(seed=0)
    print("constants hull_mass %.4f hull_inertia %.4f leg_mass %.4f leg_inertia %.5f" % (
        e.lander.mass, e.lander.inertia, e.legs[0].mass, e.legs[0].inertia))
    print("constants hull_local_com %.4f %.4f" % tuple(e.lander.localCenter))
    print("constants leg_friction %.3f hull_friction %.3f" % (
        e.legs[0].fixtures[0].friction, e.lander.fixtures[0].friction))


def exp_fuel(env):
    actions = [(-1, 0), (0.0, 0), (1e-3, 0), (0.5, 0), (1, 0), (-1, 0.5), (-1, 0.501), (-1, 0.75),
               (-1, 1), (-1, -0.75), (1, 1)]
    for a in actions:
        s, _ = env.reset(seed=1)
        s2, r, *_ = env.step(np.array(a, dtype=np.float32))
        print("fuel action %+.3f %+.3f cost %.4f" % (a[0], a[1], fuel_of(s, s2, r)))


def exp_impulse(env, n=200):
    """Velocity change of one engine step in free flight, relative to a no-fire step."""
    actions = [(1, 0), (1e-3, 0), (-1, 1), (-1, -1), (-1, 0.6)]
    for a in actions:
        dvx, dvy, dom = [], [], []
        for seed in range(n):
            env.reset(seed=seed)
            for _ in range(10):  # let the reset transient (Box2D pulls the legs in) die out
                s0, *_ = env.step(np.array([-1, 0], dtype=np.float32))
            s1, *_ = env.step(np.array([-1, 0], dtype=np.float32))
            s2, *_ = env.step(np.array(a, dtype=np.float32))
            g = (s1[3] - s0[3]) * VY
            dvx.append((s2[2] - s1[2]) * VX - (s1[2] - s0[2]) * VX)
            dvy.append((s2[3] - s1[3]) * VY - g)
            dom.append((s2[5] - s1[5]) * OM - (s1[5] - s0[5]) * OM)
        print("impulse action %+.0f %+.1f dvx %.4f sd %.4f dvy %.4f sd %.4f dom %.4f sd %.4f" % (
            a[0], a[1], np.mean(dvx), np.std(dvx), np.mean(dvy), np.std(dvy), np.mean(dom), np.std(dom)))
    for k in range(6):
        gs = []
        for seed in range(20):
            s, _ = env.reset(seed=seed)
            for _ in range(k):
                s, *_ = env.step(np.array([-1, 0], dtype=np.float32))
            s1, *_ = env.step(np.array([-1, 0], dtype=np.float32))
            gs.append((s1[3] - s[3]) * VY * FPS)
        print("impulse gravity_accel_step %d %.4f" % (k + 1, np.mean(gs)))


def exp_reset(env, n=500):
    obs = np.array([env.reset(seed=seed)[0] for seed in range(n)])
    print("reset mean " + " ".join("%.4f" % v for v in obs.mean(0)))
    print("reset sd " + " ".join("%.4f" % v for v in obs.std(0)))
    print("reset max_abs " + " ".join("%.4f" % v for v in np.abs(obs).max(0)))


def episode(env, seed, policy, max_steps=2000):
    s, _ = env.reset(seed=seed)
    trace = [(s, 0.0, False, False)]
    for t in range(max_steps):
        a = policy(s, t)
        s, r, term, trunc, _ = env.step(np.asarray(a, dtype=np.float32))
        trace.append((s, float(r), term, trunc))
        if term or trunc:
            break
    return trace


def exp_hover(env, n=20):
    for alt in (1.0, 3.0):
        rets, fuels, fires, outs, lengths, alts, last = [], [], [], [], [], [], []
        for seed in range(n):
            tr = episode(env, seed, lambda s, t: hover(s, alt))
            rets.append(sum(r for _, r, _, _ in tr))
            f = [fuel_of(tr[i][0], tr[i + 1][0], tr[i + 1][1]) for i in range(len(tr) - 1)
                 if not tr[i + 1][2]]
            fuels.append(np.mean(f))
            fires.append(np.mean([x > 0.1 for x in f]))
            lengths.append(len(tr) - 1)
            alts.append(np.mean([x[0][1] * ALT for x in tr[200:]]))
            s, r, term, trunc = tr[-1]
            last.append((term, trunc))
            outs.append("T" if trunc and not term else ("+" if r == 100 else ("-" if r == -100 else "?")))
        print("hover alt %.1f return %.2f sd %.2f per_step %.4f fuel_per_step %.4f main_fire_frac %.3f "
              "len %.0f mean_alt %.3f truncated %d/%d terminated %d/%d" % (
                  alt, np.mean(rets), np.std(rets), np.mean(rets) / np.mean(lengths), np.mean(fuels),
                  np.mean(fires), np.mean(lengths), np.mean(alts),
                  sum(tc for _, tc in last), n, sum(tm for tm, _ in last), n))
    # the time limit's last step
    tr = episode(env, 0, lambda s, t: hover(s, 1.0))
    s, r, term, trunc = tr[-1]
    print("timelimit steps %d terminated %s truncated %s last_reward %.4f last_obs %s" % (
        len(tr) - 1, term, trunc, r, " ".join("%.4f" % v for v in s)))


def outcome(r, term, trunc):
    if term and r == 100:
        return "+"
    if term and r == -100:
        return "-"
    return "T" if trunc else "?"


def exp_heuristic(env, n=50):
    rets, lens, outs, first, both, toggles, after = [], [], [], [], [], [], []
    for seed in range(n):
        tr = episode(env, seed, lambda s, t: heuristic(s))
        rets.append(sum(x[1] for x in tr))
        lens.append(len(tr) - 1)
        outs.append(outcome(tr[-1][1], tr[-1][2], tr[-1][3]))
        c = [(x[0][6] > 0, x[0][7] > 0) for x in tr]
        f = next((i for i, x in enumerate(c) if x[0] or x[1]), None)
        b = next((i for i, x in enumerate(c) if x[0] and x[1]), None)
        first.append(f if f is not None else -1)
        both.append(b if b is not None else -1)
        toggles.append(sum(c[i][k] and not c[i + 1][k] for i in range(len(c) - 1) for k in (0, 1)))
        if f is not None:
            after.append(len(tr) - 1 - f)
    print("heuristic return %.2f sd %.2f len %.1f land %d crash %d trunc %d of %d" % (
        np.mean(rets), np.std(rets), np.mean(lens), outs.count("+"), outs.count("-"), outs.count("T"), n))
    print("heuristic first_contact %.1f both_contact %.1f steps_first_contact_to_end %.1f sd %.1f "
          "leg_off_events %.2f" % (np.mean(first), np.mean(both), np.mean(after), np.std(after),
                                   np.mean(toggles)))


def settle(env, seed, post, n_post, rng):
    """Heuristic down to both legs on the ground, then `post` for up to n_post steps."""
    s, _ = env.reset(seed=seed)
    for _ in range(1000):
        s, r, term, trunc, _ = env.step(heuristic(s).astype(np.float32))
        if term or trunc:
            return None
        if s[6] and s[7]:
            break
    else:
        return None
    x0 = s[0] * XM
    offs, ret = 0, 0.0
    for t in range(n_post):
        prev = s
        s, r, term, trunc, _ = env.step(np.asarray(post(s, rng), dtype=np.float32))
        ret += r
        offs += (prev[6] and not s[6]) + (prev[7] and not s[7])
        if term or trunc:
            return t + 1, outcome(r, term, trunc), offs, (s[0] * XM - x0), ret
    return n_post, "T", offs, (s[0] * XM - x0), ret


POSTS = {
    "zero": lambda s, rng: (0.0, 0.0),
    "off": lambda s, rng: (-1.0, 0.0),
    "sac": lambda s, rng: (np.clip(rng.normal(-0.5, 0.3), -1, 1), np.clip(rng.normal(0, 0.3), -1, 1)),
    "main_only": lambda s, rng: (np.clip(rng.normal(-0.5, 0.3), -1, 1), 0.0),
    "side_only": lambda s, rng: (-1.0, np.clip(rng.normal(0, 0.3), -1, 1)),
    "sac_wide": lambda s, rng: (np.clip(rng.normal(-0.5, 0.5), -1, 1), np.clip(rng.normal(0, 0.5), -1, 1)),
    "sac_low": lambda s, rng: (np.clip(rng.normal(-1.0, 0.3), -1, 1), np.clip(rng.normal(0, 0.2), -1, 1)),
    "side_always": lambda s, rng: (-1.0, 0.75 if rng.random() < 0.5 else -0.75),
}


def exp_sleep(env, n=40, n_post=500):
    for name, post in POSTS.items():
        rng = np.random.default_rng(123)
        res = [settle(env, seed, post, n_post, rng) for seed in range(n)]
        res = [x for x in res if x is not None]
        steps = np.array([x[0] for x in res])
        outs = [x[1] for x in res]
        plus = np.array([o == "+" for o in outs])
        w = lambda k: np.mean(plus & (steps <= k))
        st = steps[plus]
        print("sleep %s n %d plus %.3f minus %.3f open %.3f within25 %.3f within50 %.3f within100 %.3f "
              "within300 %.3f median_plus %s mean_plus %s leg_off %.2f drift_m %.3f ret %.2f" % (
                  name, len(res), plus.mean(), outs.count("-") / len(res), outs.count("T") / len(res),
                  w(25), w(50), w(100), w(300),
                  "%.0f" % np.median(st) if len(st) else "nan", "%.1f" % st.mean() if len(st) else "nan",
                  np.mean([x[2] for x in res]), np.mean([abs(x[3]) for x in res]),
                  np.mean([x[4] for x in res])))


def exp_touchdown(env, n=20):
    """Hold a descent speed to the first leg contact, then cut the engines."""
    for vx in (0.0, 1.0):
        for v in (0.5, 1.0, 2.0, 3.0, 4.0, 5.0):
            outs, vys, vxs, steps, offs, bounce, slide, hull_alt = [], [], [], [], [], [], [], []
            for seed in range(n):
                s, _ = env.reset(seed=seed)
                done = False
                for _ in range(1000):
                    s, r, term, trunc, _ = env.step(descend(s, v, vx).astype(np.float32))
                    if term or trunc:
                        done = True
                        break
                    if s[6] or s[7]:
                        break
                if done:
                    outs.append("early" + outcome(r, term, trunc))
                    continue
                vys.append(s[3] * VY)
                vxs.append(s[2] * VX)
                y0, x0, maxy, off, t = s[1], s[0] * XM, s[1], 0, 0
                prev = s
                while True:
                    t += 1
                    s, r, term, trunc, _ = env.step(np.array([0, 0], dtype=np.float32))
                    maxy = max(maxy, s[1])
                    off += (prev[6] and not s[6]) + (prev[7] and not s[7])
                    prev = s
                    if term or trunc:
                        break
                outs.append(outcome(r, term, trunc))
                steps.append(t)
                offs.append(off)
                bounce.append((maxy - y0) * ALT)
                slide.append(s[0] * XM - x0)
                if outs[-1] == "+":
                    hull_alt.append(s[1] * ALT)
            ok = lambda xs: "%.3f" % np.mean(xs) if len(xs) else "nan"
            print("touchdown vx %.1f v %.1f vy_at_contact %s vx_at_contact %s land %d crash %d trunc %d early %d "
                  "steps_to_end %s leg_off %s bounce_m %s slide_m %s rest_alt_m %s" % (
                      vx, v, ok(vys), ok(vxs), outs.count("+"), outs.count("-"), outs.count("T"),
                      sum(o.startswith("early") for o in outs), ok(steps), ok(offs), ok(bounce), ok(slide),
                      ok(hull_alt)))


def exp_random(env, n=200):
    rng = np.random.default_rng(7)
    lo, hi = env.observation_space.low, env.observation_space.high
    mins, maxs, outside, rets, lens, outs = np.full(8, 1e9), np.full(8, -1e9), np.zeros(8), [], [], []
    total = 0
    for seed in range(n):
        tr = episode(env, seed, lambda s, t: rng.uniform(-1, 1, 2))
        obs = np.array([x[0] for x in tr])
        mins, maxs = np.minimum(mins, obs.min(0)), np.maximum(maxs, obs.max(0))
        outside += ((obs < lo) | (obs > hi)).sum(0)
        total += len(obs)
        rets.append(sum(x[1] for x in tr))
        lens.append(len(tr) - 1)
        outs.append(outcome(tr[-1][1], tr[-1][2], tr[-1][3]))
    print("random return %.2f sd %.2f len %.1f land %d crash %d trunc %d of %d" % (
        np.mean(rets), np.std(rets), np.mean(lens), outs.count("+"), outs.count("-"), outs.count("T"), n))
    print("random obs_min " + " ".join("%.3f" % v for v in mins))
    print("random obs_max " + " ".join("%.3f" % v for v in maxs))
    print("random outside_frac " + " ".join("%.5f" % (v / total) for v in outside))


def noisy_descent(s, rng, mu, sd):
    """A noisy policy with a bias towards descending: what SAC might do near the pad."""
    base = hover(s, 0.0)
    a0 = np.clip(base[0] + rng.normal(mu, sd), -1, 1)
    a1 = np.clip(base[1] * 0.5 + rng.normal(0, sd), -1, 1)
    return a0, a1


def exp_noisy(env, n=40):
    """Controlled to 1 m above the pad, then a noisy hover-to-ground controller to the end."""
    for mu, sd in ((0.0, 0.3), (0.0, 0.6), (-0.3, 0.6)):
        rng = np.random.default_rng(11)
        outs, lens, rets = [], [], []
        for seed in range(n):
            s, _ = env.reset(seed=seed)
            ret, t, r, term, trunc = 0.0, 0, 0, False, False
            while t < 1000:
                t += 1
                a = hover(s, 1.0) if t < 250 else noisy_descent(s, rng, mu, sd)
                s, r, term, trunc, _ = env.step(np.asarray(a, dtype=np.float32))
                ret += r
                if term or trunc:
                    break
            outs.append(outcome(r, term, trunc))
            lens.append(t)
            rets.append(ret)
        print("noisy mu %.1f sd %.1f land %d crash %d trunc %d of %d len %.0f return %.2f" % (
            mu, sd, outs.count("+"), outs.count("-"), outs.count("T"), n, np.mean(lens), np.mean(rets)))


def exp_drop(env, n=20):
    """Hover still at a height, then cut the engines: outcome by impact speed, upright, no drift."""
    for h in (0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.2):
        outs, vys, vxs, angles, mins, early = [], [], [], [], [], 0
        for seed in range(n):
            s, _ = env.reset(seed=seed)
            done = False
            for _ in range(300):
                s, r, term, trunc, _ = env.step(hover(s, h).astype(np.float32))
                if term or trunc:
                    done = True
                    break
            if done or s[6] or s[7]:
                early += 1
                continue
            vxs.append(abs(s[2] * VX))
            angles.append(abs(s[4]))
            vy, low = None, s[1]
            for _ in range(600):
                s, r, term, trunc, _ = env.step(np.array([-1, 0], dtype=np.float32))
                if vy is None and (s[6] or s[7]):
                    vy = s[3] * VY
                low = min(low, s[1])
                if term or trunc:
                    break
            vys.append(vy if vy is not None else float("nan"))
            mins.append(low * ALT)
            outs.append(outcome(r, term, trunc))
        ok = lambda xs: "%.3f" % np.nanmean(xs) if len(xs) else "nan"
        print("drop h %.2f vy_at_contact %s land %d crash %d other %d early %d |vx|_at_cut %s |angle|_at_cut %s "
              "min_alt_m %s" % (h, ok(vys), outs.count("+"), outs.count("-"),
                                len(outs) - outs.count("+") - outs.count("-"), early, ok(vxs), ok(angles), ok(mins)))


def exp_droptrace(env):
    """One drop of `exp_drop` step by step (DROP_H, DROP_SEED, DROP_TILT in the environment)."""
    import os
    h = float(os.environ.get("DROP_H", 0.95))
    seed = int(os.environ.get("DROP_SEED", 0))
    tilt = float(os.environ.get("DROP_TILT", 0.0))
    s, _ = env.reset(seed=seed)
    for t in range(300):
        a = hover(s, h)
        if tilt and t >= 270:
            a[1] = float(np.clip(-((tilt - s[4]) * 0.5 - s[5]) * 20, -1, 1))
        s, *_ = env.step(a.astype(np.float32))
    for t in range(60):
        s, r, term, trunc, _ = env.step(np.array([-1, 0], dtype=np.float32))
        print("%3d alt %7.4f vy %7.3f ang %7.4f w %7.3f legs %d%d r %.1f" % (
            t, s[1] * ALT, s[3] * VY, s[4], s[5] * OM, s[6], s[7], r))
        if term or trunc:
            break


EXPS = {
    "constants": exp_constants, "fuel": exp_fuel, "impulse": exp_impulse, "reset": exp_reset,
    "hover": exp_hover, "heuristic": exp_heuristic, "sleep": exp_sleep, "touchdown": exp_touchdown,
    "random": exp_random, "noisy": exp_noisy, "drop": exp_drop, "droptrace": exp_droptrace,
}



PULSES = {"none": (0, 0), "main_half": (1e-3, 0), "main_full": (1, 0), "side_r": (-1, 0.75),
          "side_l_full": (-1, -1)}
AFTER = (1, 2, 3, 5, 8, 12, 20)


def exp_pulse(env, n=20, wait=22):
    """Landed (heuristic to both legs, then `wait` quiet steps), one engine pulse, then quiet."""
    for name, a in PULSES.items():
        ends, outs, offs, vel = [], [], [], {k: [] for k in AFTER}
        for seed in range(n):
            s, _ = env.reset(seed=seed)
            ok = False
            for _ in range(1000):
                s, r, term, trunc, _ = env.step(heuristic(s).astype(np.float32))
                if term or trunc:
                    break
                if s[6] and s[7]:
                    ok = True
                    break
            for _ in range(wait):
                if not ok:
                    break
                s, r, term, trunc, _ = env.step(np.array([0, 0], dtype=np.float32))
                ok = not (term or trunc)
            if not ok:
                continue
            prev, off = s, 0
            s, r, term, trunc, _ = env.step(np.array(a, dtype=np.float32))
            t = 1
            while not (term or trunc) and t < 300:
                if t in vel:
                    vel[t].append((abs(s[2] * VX), abs(s[3] * VY), abs(s[5] * OM)))
                prev = s
                s, r, term, trunc, _ = env.step(np.array([0, 0], dtype=np.float32))
                off += (prev[6] and not s[6]) + (prev[7] and not s[7])
                t += 1
            ends.append(t)
            outs.append(outcome(r, term, trunc))
            offs.append(off)
        v = " ".join("t%d %.1f/%.1f/%.1f" % ((k,) + tuple(1000 * np.mean(vel[k], 0))) if vel[k] else "t%d -" % k
                     for k in AFTER)
        print("pulse %s n %d plus %d steps_to_end %.1f sd %.1f leg_off %.2f |vx|/|vy|/|w|_mm_s %s" % (
            name, len(ends), outs.count("+"), np.mean(ends), np.std(ends), np.mean(offs), v))


def exp_rest(env, n=30):
    """Where the heuristic's landed lander comes to rest."""
    alts, angs, xs = [], [], []
    for seed in range(n):
        tr = episode(env, seed, lambda s, t: heuristic(s))
        s, r, term, trunc = tr[-1]
        if term and r == 100:
            alts.append(s[1] * ALT)
            angs.append(s[4])
            xs.append(s[0] * XM)
    print("rest n %d alt_m %.4f sd %.4f angle %.4f sd %.4f x_m %.3f" % (
        len(alts), np.mean(alts), np.std(alts), np.mean(angs), np.std(angs), np.mean(xs)))


EXPS["pulse"] = exp_pulse
EXPS["rest"] = exp_rest


if __name__ == "__main__":
    env = make()
    for name in sys.argv[1:] or EXPS:
        EXPS[name](env)
        sys.stdout.flush()
