"""Evaluating a policy file: its rollout (``rollout``), eval.py's table (``evaluate``),
suites of conditions (``suite``), the flags' parsing (``inputs``, ``config``), videos
(``video``) and plots (``figures``).

Imports training, the policy file, the task, the simulator and the shared modules;
nothing of the benchmark or the command lines."""
