"""quad-rl focus: the shipped trajectories are what their code flies, the statistics are what
they say, and which modes move weight onto the worst evaluator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quad_rl.learning.evaluation import LAST_S
from quad_rl.control.focus import (DISAGREE_Q, VARIANTS, load_trajectories, main,
                                   make_trajectories, measure, summarize)
from quad_rl.sim.hover_env import HoverTaskConfig
from quad_rl.sim.physics import SimConfig


@pytest.fixture(scope='module')
def trajectories():
    return load_trajectories()


def test_the_shipped_trajectories_are_what_make_trajectories_flies(trajectories):
    # Bit for bit on the machine that made them. On another CPU (seen: an AMD EPYC) the math
    # differs in the last bit, and the PID's closed loop grows that to centimetres: 1e-16 m at
    # step 10 of the hover, 7e-11 m at step 50, 2 cm by step 100. So: the first second to
    # 1e-9 m (seen: 2e-13), and the hover each flight ends in, its mean distance to the target
    # over the last 5 s, to 5 mm (seen: 3 mm).
    made = make_trajectories()
    names = ['hovering', 'drifting', 'recovering', 'disturbed']
    assert list(made) == list(trajectories) == names
    target = np.array(HoverTaskConfig().target_position_m)
    tail = int(round(LAST_S * SimConfig().ctrl_freq_hz))  # the evaluation's last 5 s
    for name, positions in made.items():
        shipped = trajectories[name]
        assert positions.shape == (241, 3)  # 8 s at 30 Hz, no episode ended early
        np.testing.assert_allclose(positions[:30], shipped[:30], rtol=0, atol=1e-9)
        last_5s = [np.linalg.norm(p[-tail:] - target, axis=1).mean() for p in (positions, shipped)]
        assert abs(last_5s[0] - last_5s[1]) < 0.005, (name, last_5s)


def test_summary_statistics_by_hand():
    w = np.array([[0.6, 0.1, 0.1, 0.1, 0.1], [0.2] * 5, [0.0, 0.5, 0.5, 0.0, 0.0]])
    q = np.array([[0.0, 1.0, 1.0, 1.0, 1.0], [2.0, 2.0, 2.0, 2.0, 2.0],
                  [1.0, 0.5, 1.0, 1.0, 1.0]])
    reward, mean_pid = np.array([0.1, 2.0, 0.75]), q.mean(axis=1)
    s = summarize({'weights': w, 'q': q, 'reward': reward, 'mean_pid': mean_pid})
    assert s['steps'] == 3 and s['disagree_steps'] == 2  # the middle step agrees
    assert s['worst_weight'] == pytest.approx((0.6 + 0.2 + 0.5) / 3)
    assert s['worst_weight_disagree'] == pytest.approx((0.6 + 0.5) / 2)
    entropy = [-(0.6 * math.log(0.6) + 4 * 0.1 * math.log(0.1)), math.log(5), math.log(2)]
    assert s['entropy_nats'] == pytest.approx(np.mean(entropy))
    assert s['corr_mean_pid'] == pytest.approx(np.corrcoef(reward, mean_pid)[0, 1])


def test_which_modes_focus_on_the_worst_evaluator(trajectories):
    """On the drifting trajectory (the Q values span more than 0.1 at most steps): mean_pid
    weighs the worst 1/5, the seeded Q-token attention stays within 0.01 of that, the focused
    pid_terms attention and softmin put more than 0.3 on it."""
    names = ('mean_pid', 'softmin', 'frozen', 'frozen_focused')
    chosen = [v for v in VARIANTS if v[0] in names]
    rows, shown = measure([0, 1], {'drifting': trajectories['drifting']}, chosen,
                          progress=False)
    worst = {}
    for r in rows:
        assert r['disagree_steps'] > 0.5 * r['steps']
        worst.setdefault(r['variant'], []).append(r['worst_weight_disagree'])
    assert worst['mean_pid'] == [pytest.approx(0.2)]
    assert all(abs(w - 0.2) < 0.01 for w in worst['frozen'])
    assert len(worst['frozen_focused']) == 2 and min(worst['frozen_focused']) > 0.3
    assert worst['softmin'][0] > 0.3
    spread = np.ptp(shown['frozen']['drifting']['q'], axis=1)
    assert spread.max() > DISAGREE_Q


def test_bad_seed_is_one_line_and_writes_nothing(tmp_path, capsys):
    assert main(['--seeds', '0', '-3', '--out', str(tmp_path / 'out')]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("quad-rl focus: error: seeds=-3 is invalid: expected integers >= 0")
    assert not (tmp_path / 'out').exists()


def test_the_csv_reads_back_with_its_labels(tmp_path, trajectories):
    import csv
    from quad_rl.control.focus import write
    chosen = [v for v in VARIANTS if v[0] == 'frozen_focused']
    rows, shown = measure([0], {'drifting': trajectories['drifting']}, chosen, progress=False)
    write(rows, shown, tmp_path)
    back = list(csv.DictReader((tmp_path / 'focus.csv').open()))
    assert [r['label'] for r in back] == ['frozen, pid_terms, focus 2']
    assert float(back[0]['worst_weight_disagree']) == rows[0]['worst_weight_disagree']
