"""The paper's studies (§6) as experiments: a grid of training runs (axes of variants x seeds)
over the ROS graph, run in parallel, each run evaluated under one or more disturbance
conditions on the same environment metric (distance to target, rotor speed, crashes), never on
its own reward. Resumable: a finished run is never redone, an interrupted one continues from
its checkpoint. Writes results.csv, results.md, training.png and evaluation.png.

Layout: ``<out>/<experiment>/<budget>/runs/<variant>/seed_<k>/`` per run (job.json, job.log,
the training run's files, eval_<condition>.json/.npz, result.json when finished).

Modules: plan (the configs and the grid), runner (the runs, each its own process), results
(statistics and tables), figures, cli (``quad-rl experiment``)."""
