"""The benchmark stops cleanly on Ctrl-C: the lines already printed stand, a one-line
notice replaces the traceback (and the train figure's advice to resume a deleted temporary
run folder), and the exit status is 130."""

import json

from mjx_landing import bench


def test_interrupt_in_a_figure_keeps_earlier_lines_and_exits_130(monkeypatch, capsys):
    calls = []

    def fake_bench_train(base_cfg, num_envs, args, devices):
        calls.append(num_envs)
        if len(calls) == 2:
            raise KeyboardInterrupt  # what bench_train raises when a signal stopped its run
        return {"value": 500.0, "unit": "env steps/s", "devices": devices, "compile_s": 1.0,
                "compiling_calls": {"training_step": 1, "begin_evaluation": 1}}

    monkeypatch.setattr(bench, "batch_sharding", lambda n: None)
    monkeypatch.setattr(bench, "bench_train", fake_bench_train)
    assert bench.main(["--figures", "train", "--num-envs", "8", "16", "32"]) == 130
    out, err = capsys.readouterr()
    rows = [json.loads(line) for line in out.splitlines()]
    assert [(r["figure"], r["num_envs"]) for r in rows] == [("train", 8), ("train_compile", 8)]
    assert calls == [8, 16]  # nothing runs after the interrupt
    last = err.strip().splitlines()[-1]
    assert last.startswith("[bench] interrupted:") and "--resume" not in err
