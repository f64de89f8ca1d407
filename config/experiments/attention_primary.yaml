# quad-rl experiment attention_primary : the primary contrasts of the attention reward. PPO
# with the shipped recipe under five rewards: the original (D only), the mean of the five PID
# evaluators, the attention as the paper writes it (Q tokens, seeded: within 0.02 of the
# mean's weights, quad-rl focus), the attention that attends (pid_terms tokens, queries aimed
# at the worst evaluator) frozen and learned; each with the Q values as printed (clipped at
# -10, so where every Q is negative ending the episode pays) and clipped at 0 (no reward is
# negative: surviving never costs, whatever the variant). The attention's seed is each run's.
name: attention_primary
title: 'Attention reward: primary contrasts (PPO, termination as printed and clipped at 0)'
base: train_hover.yaml
attention_seed: run
figure_by: termination
axes:
  reward:
    - {name: original, label: original (D), train: {reward: {mode: env}}}
    - {name: mean, label: mean_pid, train: {reward: {mode: mean_pid}}}
    - {name: attention, label: attention (q tokens), train: {reward: {mode: frozen}}}
    - {name: focused, label: focused attention (frozen),
       train: {reward: {mode: frozen, attention_tokens: pid_terms, attention_focus: 2.0}}}
    - {name: learned, label: focused attention (learned),
       train: {reward: {mode: learned, attention_tokens: pid_terms, attention_focus: 2.0}}}
  termination:
    - {name: printed, label: 'Q >= -10', train: {reward: {q_min: -10.0}}}
    - {name: clipped, label: 'Q >= 0', train: {reward: {q_min: 0.0}}}
evaluations:
  none: {}
# The claims, each "a hovers closer than b": the attention that attends against the mean of
# the evaluators and against the original reward; the learned variant and the paper's
# attention against the mean; the mean against the original; the clip against no clip.
contrasts:
  - {name: focused_vs_mean_printed, a: {reward: focused, termination: printed},
     b: {reward: mean, termination: printed}}
  - {name: focused_vs_mean_clipped, a: {reward: focused, termination: clipped},
     b: {reward: mean, termination: clipped}}
  - {name: focused_vs_original_clipped, a: {reward: focused, termination: clipped},
     b: {reward: original, termination: clipped}}
  - {name: learned_vs_mean_clipped, a: {reward: learned, termination: clipped},
     b: {reward: mean, termination: clipped}}
  - {name: attention_vs_mean_clipped, a: {reward: attention, termination: clipped},
     b: {reward: mean, termination: clipped}}
  - {name: mean_vs_original_clipped, a: {reward: mean, termination: clipped},
     b: {reward: original, termination: clipped}}
  - {name: clipped_vs_printed_mean, a: {reward: mean, termination: clipped},
     b: {reward: mean, termination: printed}}
budgets:
  tiny: {steps: 256, seeds: 2, eval_episodes: 1, train: {n_envs: 1}}
  # A first look only: the recipe has not converged at 50 k steps, and 3 seeds a variant
  # can show nothing but large effects.
  pilot: {steps: 50000, seeds: 3, eval_episodes: 10, train: {graph: in-process}}
  # In process: for a seed it trains what the graph trains, bit for bit, and fastest.
  paper: {steps: 100000, seeds: 10, eval_episodes: 20, train: {graph: in-process}}
  converged: {steps: 250000, seeds: 10, eval_episodes: 20, train: {graph: in-process}}
default_budget: converged
