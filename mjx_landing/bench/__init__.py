"""The throughput benchmark: its measurements (``throughput``) and the sweep over batches
and devices (``sweep``).

Imports training, evaluation and everything below them; not the command lines."""
