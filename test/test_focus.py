"""quad-rl focus: the shipped trajectories are what their code flies, the statistics are what
they say, and which modes move weight onto the worst evaluator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quad_rl.focus import (DISAGREE_Q, VARIANTS, load_trajectories, main, make_trajectories,
                           measure, summarize)


@pytest.fixture(scope='module')
def trajectories():
    return load_trajectories()


def test_the_shipped_trajectories_are_what_make_trajectories_flies(trajectories):
    made = make_trajectories()
    names = ['hovering', 'drifting', 'recovering', 'disturbed']
    assert list(made) == list(trajectories) == names
    for name, positions in made.items():
        assert positions.shape == (241, 3)  # 8 s at 30 Hz, no episode ended early
        np.testing.assert_array_equal(positions, trajectories[name])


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
    from quad_rl.focus import write
    chosen = [v for v in VARIANTS if v[0] == 'frozen_focused']
    rows, shown = measure([0], {'drifting': trajectories['drifting']}, chosen, progress=False)
    write(rows, shown, tmp_path)
    back = list(csv.DictReader((tmp_path / 'focus.csv').open()))
    assert [r['label'] for r in back] == ['frozen, pid_terms, focus 2']
    assert float(back[0]['worst_weight_disagree']) == rows[0]['worst_weight_disagree']
