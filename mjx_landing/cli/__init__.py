"""The command lines, on top of everything: ``train``, ``eval``, ``bench`` and ``report``
(console scripts ``mjx-landing-train``, ``-eval``, ``-bench``, ``-report`` and
``-figures``), and ``parse`` (one-line errors for every user mistake). Each parses its
arguments before importing JAX, so ``--help`` is fast."""
