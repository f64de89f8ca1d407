# The "Which claims hold" table of docs/results.md, written by tools/results_doc.py. Each
# claim has its rows. A generated row names the study file under docs/results/ (the stem of
# its <stem>_contrasts.csv) and the contrast in it; the table prints that contrast's two
# means, Holm-adjusted p and verdict as the study computed them. An earlier study's row has
# no contrast file (those studies predate the generated statistics) and gives its verdict in
# words; its study, where given, is the file under docs/results/ whose table the words read.
# A claim's short form names it in the summary at the top of docs/results.md, which lists the
# claims by the verdicts of their rows.
- claim: the mean of the five PID evaluators hovers closer than the original reward D (Q clipped at 0)
  short: "the mean of the five PID evaluators closer than D"
  rows:
    - {budget: '100 k, 10 seeds', study: attention_primary_paper, contrast: mean_vs_original_clipped}
    - {budget: '250 k, 10 seeds', study: attention_primary_converged, contrast: mean_vs_original_clipped}
    - {budget: '100 k, D = 2 − e (k = 1)', study: attention_k_paper, contrast: mean_vs_original}
    - {budget: '250 k, SB3 default PPO hyperparameters', study: attention_recipe_converged, contrast: mean_vs_original}
- claim: the attention that attends (focused, frozen) hovers closer than D (clipped)
  short: "the focused attention closer than D"
  rows:
    - {budget: 100 k, study: attention_primary_paper, contrast: focused_vs_original_clipped}
    - {budget: 250 k, study: attention_primary_converged, contrast: focused_vs_original_clipped}
    - {budget: '100 k, k = 1', study: attention_k_paper, contrast: focused_vs_original}
    - {budget: '250 k, SB3 defaults', study: attention_recipe_converged, contrast: focused_vs_original}
- claim: the focused attention hovers closer than the mean (clipped)
  short: "the focused attention closer than the mean (clipped)"
  rows:
    - {budget: 100 k, study: attention_primary_paper, contrast: focused_vs_mean_clipped}
    - {budget: 250 k, study: attention_primary_converged, contrast: focused_vs_mean_clipped}
    - {budget: '100 k, k = 1', study: attention_k_paper, contrast: focused_vs_mean}
    - {budget: '250 k, SB3 defaults', study: attention_recipe_converged, contrast: focused_vs_mean}
- claim: the focused attention hovers closer than the mean (Q as printed, ≥ −10)
  short: "the focused attention closer than the mean (Q as printed)"
  rows:
    - {budget: 100 k, study: attention_primary_paper, contrast: focused_vs_mean_printed}
    - {budget: 250 k, study: attention_primary_converged, contrast: focused_vs_mean_printed}
- claim: the paper's attention (Q tokens) hovers closer than the mean (clipped)
  short: "the paper's attention closer than the mean"
  rows:
    - {budget: 100 k, study: attention_primary_paper, contrast: attention_vs_mean_clipped}
    - {budget: 250 k, study: attention_primary_converged, contrast: attention_vs_mean_clipped}
- claim: the learned attention hovers closer than the mean (clipped)
  short: "the learned attention closer than the mean"
  rows:
    - {budget: 100 k, study: attention_primary_paper, contrast: learned_vs_mean_clipped}
    - {budget: 250 k, study: attention_primary_converged, contrast: learned_vs_mean_clipped}
- claim: clipping Q at 0 helps the mean
  short: "clipping Q at 0 helps the mean"
  rows:
    - {budget: 100 k, study: attention_primary_paper, contrast: clipped_vs_printed_mean}
    - {budget: 250 k, study: attention_primary_converged, contrast: clipped_vs_printed_mean}
- claim: under each disturbance, PPO with the attention reward (trained with Gaussian noise) stays closer than with D (Figs. 7–12; Q clipped at 0)
  short: "the attention reward closer than D under a disturbance (Figs. 7–12)"
  rows:
    - {budget: '250 k, sine', study: fig7_12_disturbances_converged, contrast: ppo_sine}
    - {budget: '250 k, square', study: fig7_12_disturbances_converged, contrast: ppo_square}
    - {budget: '250 k, random step', study: fig7_12_disturbances_converged, contrast: ppo_random_step}
    - {budget: '250 k, Gaussian', study: fig7_12_disturbances_converged, contrast: ppo_gaussian}
- claim: the attention reward (the paper's, Q tokens) hovers closer than each single PID evaluator (Fig. 4; Q clipped at 0)
  short: "the attention reward closer than a single PID evaluator (Fig. 4)"
  rows:
    - {budget: '100 k, 10 seeds, PID 0 balanced', study: fig4_single_pid_paper, contrast: attention_vs_pid0}
    - {budget: '100 k, PID 1 stiff', study: fig4_single_pid_paper, contrast: attention_vs_pid1}
    - {budget: '100 k, PID 2 offset-averse', study: fig4_single_pid_paper, contrast: attention_vs_pid2}
    - {budget: '100 k, PID 3 damping', study: fig4_single_pid_paper, contrast: attention_vs_pid3}
    - {budget: '100 k, PID 4 lenient', study: fig4_single_pid_paper, contrast: attention_vs_pid4}
    - {budget: '250 k, 10 seeds, PID 0 balanced', study: fig4_single_pid_converged, contrast: attention_vs_pid0}
    - {budget: '250 k, PID 1 stiff', study: fig4_single_pid_converged, contrast: attention_vs_pid1}
    - {budget: '250 k, PID 2 offset-averse', study: fig4_single_pid_converged, contrast: attention_vs_pid2}
    - {budget: '250 k, PID 3 damping', study: fig4_single_pid_converged, contrast: attention_vs_pid3}
    - {budget: '250 k, PID 4 lenient', study: fig4_single_pid_converged, contrast: attention_vs_pid4}
- claim: attention "exhibits greater stability" than a single evaluator (Fig. 4)
  short: "attention \"exhibits greater stability\" than a single evaluator (Fig. 4)"
  rows:
    - {budget: 'earlier, 50 k', study: earlier_50k, verdict: 'mixed (spread narrower than three of five; mean not shown)'}
    - {budget: '100 k (no declared contrast)', study: fig4_single_pid_paper, verdict: 'not shown (interval ± 13 mm: narrower than one of five, wider than four)'}
    - {budget: '250 k (no declared contrast)', study: fig4_single_pid_converged, verdict: 'mixed (interval ± 6 mm: narrower than two of five, wider than three)'}
- claim: attention no worse than D or any single evaluator (our reading of §6.1, not the paper's
    words; it says the attention "reduces the determinative impact of a single PID controller")
  short: attention no worse than D or any single evaluator (§6.1, as read here)
  rows:
    - {budget: 'earlier, 50 k', study: earlier_50k, verdict: '**contradicted** (Fig. 4: PID 2, PID 3; Fig. 13 crash rates)'}
    - {budget: 100 k, study: fig4_single_pid_paper, verdict: 'not contradicted (Fig. 4: no evaluator shown closer, Holm p ≥ 0.23)'}
    - {budget: 250 k, study: fig4_single_pid_converged, verdict: '**contradicted** (Fig. 4: PID 1, the row above)'}
- claim: attention keeps the training reward from declining (Figs. 5–6)
  short: "attention keeps the training reward from declining (Fig. 5)"
  rows:
    - {budget: 'earlier, 50 k', study: earlier_50k, verdict: 'holds on the environment''s metric (a Multi-PID vs D effect)'}
    - {budget: '100 k, 10 seeds (no declared contrast)', study: fig5_6_learning_rates_paper, verdict: 'not shown (the return in D rises to the end under both rewards: no decline to prevent)'}
- claim: attention gives better control at every learning rate (Fig. 6)
  short: "the attention reward closer than D, per learning rate (Fig. 6)"
  rows:
    - {budget: 'earlier, 50 k', study: earlier_50k, verdict: not shown}
    - {budget: '100 k, 10 seeds, lr 1e-4', study: fig5_6_learning_rates_paper, contrast: attention_vs_original_lr1e-4}
    - {budget: '100 k, lr 2e-4', study: fig5_6_learning_rates_paper, contrast: attention_vs_original_lr2e-4}
    - {budget: '100 k, lr 5e-4', study: fig5_6_learning_rates_paper, contrast: attention_vs_original_lr5e-4}
- claim: all three algorithms benefit from attention under wind (Fig. 13)
  short: "the attention reward closer than D under unseen turbulence or wind (Fig. 13)"
  rows:
    - {budget: 'earlier, 50 k', study: earlier_50k, verdict: not shown once corrected}
    - {budget: '250 k, PPO, 9 seeds a side, no disturbance', study: fig13_wind_converged, contrast: ppo_none}
    - {budget: '250 k, PPO, Dryden', study: fig13_wind_converged, contrast: ppo_dryden}
    - {budget: '250 k, PPO, ARMA wind', study: fig13_wind_converged, contrast: ppo_wind}
