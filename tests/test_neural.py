"""The inverse-dynamics net: LM, the file format in Python and Rust, features, Neuro-PD in closed loop."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pytest
import torch

import hopper
from hopper import neural
from hopper.control import PD, RLS, NeuroPD, step_responses
from hopper.errors import ModelFileError, ParameterError
from hopper.neural import ModelMismatchWarning, lm
from hopper.neural.trainer import TrainSettings, split_by_run
from hopper.reproduce import FIG7_SCHEDULE


def _net(sizes: list[int], seed: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
    g = torch.Generator().manual_seed(seed)
    return [
        (
            torch.randn(o, i, generator=g, dtype=torch.float64),
            torch.randn(o, generator=g, dtype=torch.float64),
        )
        for i, o in zip(sizes[:-1], sizes[1:], strict=True)
    ]


def test_jacobian_matches_autograd_for_two_hidden_layers() -> None:
    w = _net([3, 7, 5, 1], 1)
    x = torch.randn(40, 3, dtype=torch.float64)
    flat = lm._flatten(w)
    expected = torch.autograd.functional.jacobian(lambda f: lm.forward(lm._unflatten(w, f), x), flat)
    y, j = lm.jacobian(w, x, torch.empty(64, flat.numel(), dtype=torch.float64), chunk=16)
    assert torch.max(torch.abs(expected - j)) < 1e-12
    torch.testing.assert_close(y, lm.forward(w, x), rtol=0, atol=1e-12)
    # Without `out`: a contiguous array of the same values (to rounding: one chunk of 40 samples
    # is not three of 16 to the bit in every torch build); float32 inputs give float32.
    _, fresh = lm.jacobian(w, x)
    assert fresh.is_contiguous()
    torch.testing.assert_close(fresh, j, rtol=0, atol=1e-12)
    _, single = lm.jacobian(w, x.float())
    assert single.dtype == torch.float32
    assert torch.max(torch.abs(single.double() - expected)) < 1e-3 * torch.max(torch.abs(expected))


def test_normal_equations_sum_the_jacobian_over_chunks() -> None:
    """J^T J and J^T e from chunks (a last partial one, with and without the activation cache)
    equal the products of the whole Jacobian."""
    w = _net([3, 5, 4, 1], 4)
    x = torch.randn(1000, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    t = torch.randn(1000, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    y, j = lm.jacobian(w, x)
    mats, xt = lm._augmented(w), lm._inputs_t(x)
    shapes = [tuple(m.shape) for m in mats]
    for chunk in (1, 7, 999, 1000, 5000):
        cache = lm._new_cache(1000, chunk, shapes)
        lm._evaluate(mats, xt, t, chunk, cache)
        for use in (None, cache):
            jtj, jte = lm._normal_equations(mats, xt, t, chunk, use)
            torch.testing.assert_close(jtj, j.T @ j, rtol=1e-12, atol=1e-9)
            torch.testing.assert_close(jte, j.T @ (y - t), rtol=1e-12, atol=1e-9)
    with pytest.raises(ValueError, match="cache"):
        lm._normal_equations(mats, xt, t, 100, lm._new_cache(1000, 64, shapes))


def test_lm_recovers_a_known_net() -> None:
    """Data from a 2-3-1 tanh net: LM from a start in the truth's basin (the weights off by 30 %
    of a unit normal) drives the MSE to round-off. Inputs and start are seeded: nothing here
    depends on the global torch generator, which other tests move."""
    truth = _net([2, 3, 1], 2)
    x = torch.rand(400, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(1)) * 4 - 2
    t = lm.forward(truth, x)
    noise = _net([2, 3, 1], 10)
    start = [(w + 0.3 * nw, b + 0.3 * nb) for (w, b), (nw, nb) in zip(truth, noise, strict=True)]
    before = float(torch.mean((lm.forward(start, x) - t) ** 2))
    result = lm.levenberg_marquardt(start, x, t, settings=lm.LMSettings(epochs=400, goal=1e-20, chunk=128))
    after = float(torch.mean((lm.forward(result.weights, x) - t) ** 2))
    assert before > 0.1
    assert after < 1e-12, (after, result.stop_reason)
    # trainlm semantics: from mu = 1e-3, x10 per rejected trial and /10 per accepted step, so
    # each epoch's mu is the last one times 10^j / 10 with j >= 0 rejected trials.
    mus = [1e-3] + [h["mu"] for h in result.history]
    steps = np.log10(np.array(mus[1:]) / np.array(mus[:-1]))
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)
    assert steps.min() == pytest.approx(-1.0)


def test_a_singular_normal_matrix_raises_mu_instead_of_failing(monkeypatch: pytest.MonkeyPatch) -> None:
    """Two identical inputs give J^T J identical rows, singular: at a tiny mu its Cholesky
    factorisation fails on rounding. trainlm treats that as a failed trial and raises mu, and
    training goes on to fit the data."""
    g = torch.Generator().manual_seed(3)
    x = torch.rand(300, 2, dtype=torch.float64, generator=g) * 2 - 1
    x[:, 1] = x[:, 0]
    t = torch.sin(2 * x[:, 0])
    start = _net([2, 4, 1], 5)
    failed = []
    damped_step = lm._damped_step

    def spy(jtj: torch.Tensor, jte: torch.Tensor, mu: float, eye: torch.Tensor) -> torch.Tensor | None:
        step = damped_step(jtj, jte, mu, eye)
        if step is None:
            failed.append(mu)
        return step

    monkeypatch.setattr(lm, "_damped_step", spy)
    result = lm.levenberg_marquardt(start, x, t, settings=lm.LMSettings(epochs=60, mu=1e-300, chunk=64))
    assert failed and failed[0] == 1e-300, "the first trial's factorisation must fail"
    assert result.history, result.stop_reason
    after = float(torch.mean((lm.forward(result.weights, x) - t) ** 2))
    assert after < 1e-3 * float(torch.mean(t**2)), (after, result.stop_reason)


def test_mu_never_underflows_to_zero() -> None:
    """From the smallest float, accepted steps would divide mu down to 0, where mu_inc could
    never raise it again and a failing trial would loop forever: it stops at a floor."""
    x = torch.linspace(-1, 1, 50, dtype=torch.float64)[:, None]
    t = torch.tanh(x[:, 0])
    settings = lm.LMSettings(epochs=30, mu=5e-324, min_grad=0.0, chunk=16)
    result = lm.levenberg_marquardt(_net([1, 2, 1], 6), x, t, settings=settings)
    assert all(h["mu"] > 0 for h in result.history)


@pytest.mark.parametrize(
    "field, value",
    [
        ("mu", 0.0),
        ("mu", float("nan")),
        ("mu_inc", 1.0),
        ("mu_dec", 1.5),
        ("mu_max", 1e-4),
        ("mu_max", float("inf")),
        ("epochs", 0),
        ("max_fail", 0),
        ("min_grad", -1.0),
        ("goal", -1.0),
        ("chunk", 0),
        ("chunk", 1.5),
        ("epochs", "x"),
        ("min_grad", float("nan")),
        ("goal", float("inf")),
        ("mu", "x"),
    ],
)
def test_bad_lm_settings_are_named(field: str, value: float) -> None:
    with pytest.raises(ParameterError) as err:
        lm.LMSettings(**{field: value})
    assert err.value.name == field


def test_lm_needs_samples_matching_its_targets() -> None:
    w = _net([2, 3, 1], 1)
    for x, t in [
        (torch.empty(0, 2, dtype=torch.float64), torch.empty(0, dtype=torch.float64)),
        (torch.zeros(5, 2, dtype=torch.float64), torch.zeros(4, dtype=torch.float64)),
    ]:
        with pytest.raises(ParameterError, match="samples"):
            lm.levenberg_marquardt(w, x, t)


def test_stopping_failed_trials_early_changes_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    """A trial is abandoned once its partial sum of squares passes the current error; the
    weights, errors and mu of every epoch are those of trials evaluated to the end."""
    truth = _net([3, 6, 1], 4)
    x = torch.rand(3000, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(2)) * 4 - 2
    t = lm.forward(truth, x) + 0.01 * torch.randn(
        3000, dtype=torch.float64, generator=torch.Generator().manual_seed(3)
    )
    settings = lm.LMSettings(epochs=40, chunk=256)
    early = lm.levenberg_marquardt(_net([3, 6, 1], 5), x, t, settings=settings)
    full_evaluate = lm._evaluate
    stopped = []

    def to_the_end(mats, xa, tt, chunk, into, above=float("inf")):  # type: ignore[no-untyped-def]
        stopped.append(full_evaluate(mats, xa, tt, chunk, into, above) == float("inf"))
        return full_evaluate(mats, xa, tt, chunk, into)

    monkeypatch.setattr(lm, "_evaluate", to_the_end)
    full = lm.levenberg_marquardt(_net([3, 6, 1], 5), x, t, settings=settings)
    assert any(stopped), "no trial was stopped early: the test shows nothing"
    assert [h["mse"] for h in early.history] == [h["mse"] for h in full.history]
    assert [h["mu"] for h in early.history] == [h["mu"] for h in full.history]
    for (a, b), (c, d) in zip(early.weights, full.weights, strict=True):
        assert torch.equal(a, c) and torch.equal(b, d)


def test_lm_stops_after_six_validation_failures_and_keeps_the_best() -> None:
    g = torch.Generator().manual_seed(4)
    x = torch.rand(60, 1, dtype=torch.float64, generator=g)
    t = torch.sin(6 * x[:, 0]) + 0.3 * torch.randn(60, dtype=torch.float64, generator=g)
    xv = torch.rand(60, 1, dtype=torch.float64, generator=g)
    tv = torch.sin(6 * xv[:, 0])
    r = lm.levenberg_marquardt(_net([1, 30, 1], 5), x, t, xv, tv, lm.LMSettings(epochs=500))
    assert r.stop_reason == "max_fail"
    vals = [h["val_mse"] for h in r.history]
    assert len(vals) == r.best_epoch + 6
    assert min(vals) == vals[r.best_epoch - 1]
    # The returned weights are the best epoch's, not the last one's: their validation MSE is the
    # one recorded at best_epoch, and the last epoch's was another.
    returned = float(torch.mean((lm.forward(r.weights, xv) - tv) ** 2))
    assert returned == pytest.approx(vals[r.best_epoch - 1], rel=1e-10, abs=0)
    assert vals[-1] != pytest.approx(vals[r.best_epoch - 1], rel=1e-6, abs=0)
    assert returned != pytest.approx(vals[-1], rel=1e-6, abs=0)


def test_lm_settings_default_to_trainlm() -> None:
    """MATLAB trainlm's defaults: mu 1e-3, mu_dec 0.1, mu_inc 10, mu_max 1e10, max_fail 6,
    min_grad 1e-7, goal 0."""
    s = lm.LMSettings()
    assert (s.mu, s.mu_dec, s.mu_inc, s.mu_max) == (1e-3, 0.1, 10.0, 1e10)
    assert (s.max_fail, s.min_grad, s.goal) == (6, 1e-7, 0.0)


def test_lm_stops_at_once_on_a_vanishing_gradient() -> None:
    """Targets of a known net (plus 1e-10 noise, so the MSE is above the goal of 0) and training
    from that net: the gradient is far below min_grad = 1e-7, so LM stops at the first epoch
    with the start weights. Without the min_grad stop the same start takes steps."""
    truth = _net([2, 3, 1], 2)
    g = torch.Generator().manual_seed(7)
    x = torch.rand(200, 2, dtype=torch.float64, generator=g) * 4 - 2
    t = lm.forward(truth, x) + 1e-10 * torch.randn(200, dtype=torch.float64, generator=g)
    r = lm.levenberg_marquardt(truth, x, t, settings=lm.LMSettings(epochs=20, chunk=64))
    assert r.stop_reason == "min_grad"
    assert r.history == [] and r.best_epoch == 0
    for (a, b), (c, d) in zip(r.weights, truth, strict=True):
        assert torch.equal(a, c) and torch.equal(b, d)
    free = lm.levenberg_marquardt(truth, x, t, settings=lm.LMSettings(epochs=3, min_grad=0.0, chunk=64))
    assert free.stop_reason != "min_grad" and free.history


def test_lm_min_grad_is_on_the_gradient_of_the_mean_squared_error() -> None:
    """trainlm's gradient is that of the MSE, 2 J^T e / n: the stop must not depend on how many
    samples the error is summed over."""
    start = _net([2, 3, 1], 4)
    g = torch.Generator().manual_seed(8)
    x = torch.rand(500, 2, dtype=torch.float64, generator=g) * 4 - 2
    t = torch.sin(x[:, 0]) * x[:, 1]
    y, j = lm.jacobian(start, x)
    gradient = 2.0 * float(torch.linalg.vector_norm(j.T @ (y - t))) / x.shape[0]
    above = lm.LMSettings(epochs=5, chunk=64, min_grad=1.01 * gradient)
    assert lm.levenberg_marquardt(start, x, t, settings=above).stop_reason == "min_grad"
    below = lm.LMSettings(epochs=5, chunk=64, min_grad=0.99 * gradient)
    assert lm.levenberg_marquardt(start, x, t, settings=below).history


def test_lm_stops_when_mu_passes_mu_max_with_the_weights_unchanged(monkeypatch: pytest.MonkeyPatch) -> None:
    """All weights 0 and targets +-1 of zero sum: J^T e is exactly 0 (a stationary point, MSE 1),
    so every step is 0 and none lowers the error. With min_grad = 0 that does not stop training:
    mu is raised x10 from 1e-3 until it passes mu_max, then LM stops with "mu_max" and the start
    weights, before recording any epoch."""
    start = [
        (torch.zeros(o, i, dtype=torch.float64), torch.zeros(o, dtype=torch.float64))
        for i, o in [(2, 4), (4, 1)]
    ]
    x = torch.rand(100, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(8)) * 2 - 1
    t = torch.tensor([1.0, -1.0], dtype=torch.float64).repeat(50)
    tried = []
    damped_step = lm._damped_step

    def spy(jtj: torch.Tensor, jte: torch.Tensor, mu: float, eye: torch.Tensor) -> torch.Tensor | None:
        tried.append(mu)
        return damped_step(jtj, jte, mu, eye)

    monkeypatch.setattr(lm, "_damped_step", spy)
    settings = lm.LMSettings(epochs=5, min_grad=0.0, chunk=32)
    r = lm.levenberg_marquardt(start, x, t, settings=settings)
    assert r.stop_reason == "mu_max"
    assert r.history == [] and r.best_epoch == 0
    for (a, b), (c, d) in zip(r.weights, start, strict=True):
        assert torch.equal(a, c) and torch.equal(b, d)
    # Every trial of the one epoch, mu x10 from 1e-3 up to the last at or below mu_max.
    assert tried[0] == 1e-3 and tried[-1] <= settings.mu_max < tried[-1] * settings.mu_inc
    np.testing.assert_allclose(np.array(tried[1:]) / np.array(tried[:-1]), 10.0, rtol=1e-12)


def test_lm_forms_the_normal_equations_in_float64_from_float32_data(monkeypatch: pytest.MonkeyPatch) -> None:
    """float32 inputs and targets are trained in float64: J^T J reaches the damped step as
    float64, and the result is that of the same values given as float64, bit for bit."""
    truth = _net([2, 3, 1], 2)
    g = torch.Generator().manual_seed(9)
    x = (torch.rand(300, 2, dtype=torch.float64, generator=g) * 4 - 2).float()
    t = (lm.forward(truth, x.double()) + 0.01 * torch.randn(300, dtype=torch.float64, generator=g)).float()
    dtypes = []
    damped_step = lm._damped_step

    def spy(jtj: torch.Tensor, jte: torch.Tensor, mu: float, eye: torch.Tensor) -> torch.Tensor | None:
        dtypes.append((jtj.dtype, jte.dtype))
        return damped_step(jtj, jte, mu, eye)

    monkeypatch.setattr(lm, "_damped_step", spy)
    settings = lm.LMSettings(epochs=15, chunk=64)
    single = lm.levenberg_marquardt(_net([2, 3, 1], 3), x, t, settings=settings)
    assert dtypes and set(dtypes) == {(torch.float64, torch.float64)}
    double = lm.levenberg_marquardt(_net([2, 3, 1], 3), x.double(), t.double(), settings=settings)
    assert len(single.history) == len(double.history) == 15
    assert [h["mse"] for h in single.history] == [h["mse"] for h in double.history]
    for (a, b), (c, d) in zip(single.weights, double.weights, strict=True):
        assert a.dtype == b.dtype == torch.float64
        assert torch.equal(a, c) and torch.equal(b, d)


def _table(runs: int = 3, hops: int = 4) -> pa.Table:
    rows = {"run": [], "hop": [], "control": [], "measured_apex_m": [], "initial_foot_height_m": []}
    for r in range(runs):
        for k in range(hops):
            rows["run"].append(r)
            rows["hop"].append(k)
            rows["control"].append(0.5 + 0.01 * k + r)
            rows["measured_apex_m"].append(0.1 * (k + 1) + r)
            rows["initial_foot_height_m"].append(0.05 + r)
    return pa.table(rows)


def test_training_arrays_pair_each_hop_with_its_start_apex() -> None:
    d = neural.training_arrays(_table(), ("apex_m", "apex_change_m", "previous_control", "target_apex_m"))
    # Hop 0 of each run has no previous control: dropped; 3 rows per run remain.
    assert len(d) == 9
    first = d.x[d.run == 1][0]  # hop 1 of run 1
    np.testing.assert_allclose(first, [1.1, 1.1 - 1.05, 1.5, 1.2])
    assert d.y[d.run == 1][0] == pytest.approx(1.51)
    with pytest.raises(ParameterError, match="unknown"):
        neural.training_arrays(_table(), ("apex_speed",))


def test_a_dataset_missing_a_column_is_named(tmp_path, capsys) -> None:
    import pyarrow.parquet as pq

    from hopper.cli import main

    table = _table().drop_columns(["initial_foot_height_m", "control"])
    with pytest.raises(ParameterError, match="lacks column.* control, initial_foot_height_m") as info:
        neural.training_arrays(table)
    assert info.value.name == "source"
    folder = tmp_path / "ds"
    folder.mkdir()
    pq.write_table(table, folder / "part-000000.parquet")
    assert main(["train", str(folder), "--out", str(tmp_path / "m.safetensors"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "initial_foot_height_m" in err and str(folder) in err and len(err.splitlines()) == 1


def test_split_is_by_run_and_seeded() -> None:
    runs = np.repeat(np.arange(50), 4)
    a = split_by_run(runs, (0.6, 0.2, 0.2), seed=1)
    b = split_by_run(runs, (0.6, 0.2, 0.2), seed=1)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    for mask in a:
        assert set(runs[mask]).isdisjoint(set(runs[~mask]))
    assert sum(m.sum() for m in a) == runs.size
    # The fractions of the 50 runs, exactly: 30 / 10 / 10 whole runs (4 rows each), no run in two
    # parts, and every run in one.
    parts = [set(runs[mask].tolist()) for mask in a]
    assert [len(p) for p in parts] == [30, 10, 10]
    assert [int(mask.sum()) for mask in a] == [120, 40, 40]
    assert not (parts[0] & parts[1] or parts[0] & parts[2] or parts[1] & parts[2])
    assert parts[0] | parts[1] | parts[2] == set(range(50))
    assert not np.any(a[0] & a[1]) and not np.any(a[0] & a[2]) and not np.any(a[1] & a[2])


@pytest.fixture(scope="module")
def small_data(tmp_path_factory: pytest.TempPathFactory) -> neural.TrainingData:
    out = tmp_path_factory.mktemp("data") / "ds"
    neural.make_dataset(out, neural.dataset_spec(300, hops=8, control_variable="duty", seed=3), quiet=True)
    return neural.training_arrays(out)


@pytest.fixture(scope="module")
def small_model(small_data: neural.TrainingData) -> neural.Network:
    model = neural.train(small_data, TrainSettings(epochs=30, seed=1), progress=False)
    assert model.metrics["epochs"] >= 1
    return model.network


@pytest.mark.parametrize("method", ["adam", "lbfgs"])
def test_gradient_methods_train_wider_nets(small_data: neural.TrainingData, method: str) -> None:
    model = neural.train(small_data, TrainSettings(method=method, hidden=(16, 16), epochs=4), progress=False)
    history = [h["mse"] for h in model.history]
    assert history[-1] < history[0]
    assert model.network.layer_sizes == [3, 16, 16, 1]
    assert model.metrics["rmse_test"] < float(np.std(small_data.y))


@pytest.mark.parametrize(
    ("method", "options", "seed"),
    [("adam", {"learning_rate": 0.1, "batch_size": 16}, 1), ("lbfgs", {"hidden": (8,)}, 3)],
)
def test_gradient_methods_keep_the_best_validation_epoch(
    small_data: neural.TrainingData, method: str, options: dict, seed: int
) -> None:
    """Adam and L-BFGS, like LM, return the weights of the epoch of least validation error, not
    the last epoch's: on 20 runs a high learning rate (Adam) or L-BFGS's full steps overfit, the
    validation error rises for `max_fail` epochs and training stops. The metrics (the history's
    validation MSE is of the scaled output) and the net's own predictions on the validation runs
    are those of the best epoch."""
    from safetensors.numpy import load

    keep = np.isin(small_data.run, np.unique(small_data.run)[:20])
    data = _changed(small_data, x=small_data.x[keep], y=small_data.y[keep], run=small_data.run[keep])
    settings = TrainSettings(method=method, epochs=40, seed=seed, **options)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny tensors: on a loaded machine more threads only contend
    try:
        model = neural.train(data, settings, progress=False)
    finally:
        torch.set_num_threads(threads)
    vals = [h["val_mse"] for h in model.history]
    best = int(np.argmin(vals))
    assert model.metrics["stop_reason"] == "max_fail", vals
    assert len(vals) == best + 1 + settings.max_fail
    assert vals[-1] > 1.05 * vals[best], "the validation error did not rise: the test shows nothing"
    y_std = float(load(model.network.to_bytes())["output_std"][0])
    assert model.metrics["rmse_validation"] == pytest.approx(np.sqrt(vals[best]) * y_std, rel=1e-12)
    _, val_m, _ = split_by_run(data.run, settings.split, settings.seed)
    predicted = model.network.predict(data.x[val_m])
    rmse = float(np.sqrt(np.mean((predicted - data.y[val_m]) ** 2)))
    assert rmse == pytest.approx(np.sqrt(vals[best]) * y_std, rel=1e-12)


def test_bad_settings_are_named(small_data: neural.TrainingData) -> None:
    for settings, name in [
        (TrainSettings(method="sgd"), "method"),
        (TrainSettings(hidden=()), "hidden"),
        (TrainSettings(split=(0.5, 0.1, 0.1)), "split"),
        # No training part: rejected before any epoch, not after them all.
        (TrainSettings(split=(0, 1, 0), method="adam"), "split"),
        (TrainSettings(split=(0, 0, 1)), "split"),
        (TrainSettings(split=(float("nan"), 0.5, 0.5)), "split"),
        (TrainSettings(scaling="zscore"), "scaling"),
        # A NaN learning rate would train NaN weights; the others reach torch or numpy unchecked.
        (TrainSettings(method="adam", learning_rate=float("nan")), "learning_rate"),
        (TrainSettings(hidden=(1.5,)), "hidden"),
        (TrainSettings(hidden="15"), "hidden"),  # type: ignore[arg-type]
        (TrainSettings(epochs=2.5), "epochs"),  # type: ignore[arg-type]
        (TrainSettings(seed=-1), "seed"),
        (TrainSettings(batch_size=0), "batch_size"),
        (TrainSettings(max_fail=0), "max_fail"),
        (TrainSettings(chunk=True), "chunk"),
        (TrainSettings(split=("a", 0.5, 0.5)), "split"),  # type: ignore[arg-type]
    ]:
        with pytest.raises(ParameterError, match=name) as info:
            neural.train(small_data, settings, progress=False)
        assert info.value.name == name


@pytest.mark.parametrize("scaling", ["standard", "minmax"])
def test_the_stored_scaling_comes_from_the_training_split(
    small_data: neural.TrainingData, scaling: str, tmp_path
) -> None:
    from safetensors.numpy import load_file

    settings = TrainSettings(epochs=2, seed=1, scaling=scaling)
    neural.train(small_data, settings, progress=False).save(tmp_path / "net.safetensors")
    stored = load_file(str(tmp_path / "net.safetensors"))
    train_m, _, _ = split_by_run(small_data.run, settings.split, settings.seed)
    x, y = small_data.x[train_m], small_data.y[train_m]
    x_scaled = (x - stored["input_mean"]) / stored["input_std"]
    y_scaled = (y - stored["output_mean"][0]) / stored["output_std"][0]
    if scaling == "minmax":  # MATLAB's mapminmax: each column's training range onto [-1, 1]
        np.testing.assert_allclose(x_scaled.min(axis=0), -1.0, atol=1e-12)
        np.testing.assert_allclose(x_scaled.max(axis=0), 1.0, atol=1e-12)
        assert y_scaled.min() == pytest.approx(-1.0, abs=1e-12) and y_scaled.max() == pytest.approx(
            1.0, abs=1e-12
        )
    else:
        np.testing.assert_allclose(x_scaled.mean(axis=0), 0.0, atol=1e-9)
        np.testing.assert_allclose(x_scaled.std(axis=0), 1.0, atol=1e-9)
        assert y_scaled.mean() == pytest.approx(0.0, abs=1e-9) and y_scaled.std() == pytest.approx(
            1.0, abs=1e-9
        )


def test_too_few_runs_for_a_split_part_are_named() -> None:
    runs = np.repeat(np.arange(3), 4)
    # 3 runs at 70/15/15: no whole run for validation or test.
    with pytest.raises(ParameterError, match="validation part") as info:
        split_by_run(runs, (0.7, 0.15, 0.15), seed=0)
    assert info.value.name == "split"
    with pytest.raises(ParameterError, match="training part"):
        split_by_run(np.zeros(8), (0.3, 0.7, 0.0), seed=0)
    train_m, val_m, test_m = split_by_run(runs, (2 / 3, 1 / 3, 0.0), seed=0)
    assert [len(set(runs[m])) for m in (train_m, val_m, test_m)] == [2, 1, 0]
    data = neural.training_arrays(_table(runs=3, hops=6))
    with pytest.raises(ParameterError, match="split"):
        neural.train(data, TrainSettings(epochs=1), progress=False)


def test_training_is_reproducible(small_model: neural.Network, tmp_path) -> None:
    neural.make_dataset(
        tmp_path / "ds", neural.dataset_spec(300, hops=8, control_variable="duty", seed=3), quiet=True
    )
    again = neural.train(
        neural.training_arrays(tmp_path / "ds"), TrainSettings(epochs=30, seed=1), progress=False
    )
    # The weights bit for bit (the metadata also holds the training time, which varies).
    assert again.network.metadata["model_hash"] == small_model.metadata["model_hash"]
    x = np.random.default_rng(1).uniform(0.0, 0.2, size=(50, 3))
    np.testing.assert_array_equal(again.network.predict(x), small_model.predict(x))


def test_saved_net_gives_the_same_outputs_in_python_and_rust(small_model: neural.Network, tmp_path) -> None:
    from safetensors.numpy import load_file

    path = tmp_path / "net.safetensors"
    small_model.save(path)
    tensors = load_file(str(path))  # the reference safetensors reader
    back = neural.Network.load(path)
    x = np.random.default_rng(0).uniform([0.0, -0.1, 0.0], [0.25, 0.1, 0.25], size=(200, 3))
    a = (x - tensors["input_mean"]) / tensors["input_std"]
    a = np.tanh(a @ tensors["layers.0.weight"].T + tensors["layers.0.bias"])
    y = a @ tensors["layers.1.weight"].T + tensors["layers.1.bias"]
    numpy_u = tensors["output_mean"][0] + tensors["output_std"][0] * y[:, 0]
    np.testing.assert_allclose(back.predict(x), numpy_u, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(back.predict(x), small_model.predict(x))
    meta = back.metadata
    assert meta["inputs"] == "apex_m,apex_change_m,target_apex_m"
    assert meta["params_hash"] == neural.params_hash(hopper.Params.default())
    assert json.loads(meta["training"])["method"] == "lm"


def test_a_trained_net_keeps_its_float64_weights(
    small_data: neural.TrainingData, monkeypatch: pytest.MonkeyPatch, tmp_path
) -> None:
    """The file holds the weights as trained, in float64 (not rounded to float32): the saved
    tensors equal the trained ones bit for bit, `predict` matches the float64 forward pass of
    the trained weights to rounding, and its RMSE on each split is the one the metrics give."""
    import struct

    from safetensors.numpy import load

    from hopper.neural import trainer

    trained: list[list[tuple[torch.Tensor, torch.Tensor]]] = []
    to_network = trainer._to_network

    def spy(weights: list[tuple[torch.Tensor, torch.Tensor]], *args: object) -> neural.Network:
        trained.append([(w.clone(), b.clone()) for w, b in weights])
        return to_network(weights, *args)  # type: ignore[arg-type]

    monkeypatch.setattr(trainer, "_to_network", spy)
    settings = TrainSettings(epochs=3, seed=2)
    model = neural.train(small_data, settings, progress=False)
    (weights,) = trained
    path = tmp_path / "net.safetensors"
    model.save(path)
    data = path.read_bytes()
    (length,) = struct.unpack_from("<Q", data)
    header = json.loads(data[8 : 8 + length])
    assert {v["dtype"] for k, v in header.items() if k != "__metadata__"} == {"F64"}
    tensors = load(data)
    for i, (w, b) in enumerate(weights):
        assert w.dtype == b.dtype == torch.float64
        np.testing.assert_array_equal(tensors[f"layers.{i}.weight"], w.numpy())
        np.testing.assert_array_equal(tensors[f"layers.{i}.bias"], b.numpy())
    x = small_data.x
    scaled = torch.from_numpy((x - tensors["input_mean"]) / tensors["input_std"])
    with torch.no_grad():
        out = lm.forward(weights, scaled).numpy()
    expected = tensors["output_mean"][0] + tensors["output_std"][0] * out
    np.testing.assert_allclose(model.network.predict(x), expected, rtol=0, atol=1e-12)
    masks = split_by_run(small_data.run, settings.split, settings.seed)
    for name, mask in zip(("train", "validation", "test"), masks, strict=True):
        rmse = float(np.sqrt(np.mean((model.network.predict(x[mask]) - small_data.y[mask]) ** 2)))
        assert rmse == pytest.approx(model.metrics[f"rmse_{name}"], rel=1e-12), name


def test_corrupt_or_mismatched_files_give_a_clear_error(small_model: neural.Network, tmp_path) -> None:
    good = small_model.to_bytes()
    (tmp_path / "cut.safetensors").write_bytes(good[: len(good) // 2])
    with pytest.raises(ModelFileError, match="cut.safetensors"):
        neural.Network.load(tmp_path / "cut.safetensors")
    import pickle

    (tmp_path / "pickle.safetensors").write_bytes(pickle.dumps({"weights": [1.0]}))
    with pytest.raises(ModelFileError, match="safetensors"):
        neural.Network.load(tmp_path / "pickle.safetensors")
    with pytest.raises(ModelFileError, match="no model file"):
        neural.Network.load(tmp_path / "missing.safetensors")
    from safetensors.numpy import save

    foreign = save({"w": np.zeros(3)}, metadata={"format": "pt"})
    with pytest.raises(ModelFileError, match="format"):
        neural.Network.from_bytes(foreign)
    # A duty-cycle net on a stroke-controlled run.
    with pytest.raises(ModelFileError, match="duty"):
        hopper.simulate(hopper.Params.default(), hops=3, control=NeuroPD(setpoint=0.2, model=small_model))
    with pytest.raises(ValueError, match="columns"):
        small_model.predict(np.zeros((2, 4)))


def _rewritten(data: bytes, weight_delta: float = 0.0, **metadata: str) -> bytes:
    """A net's file with `weight_delta` added to its first weight and metadata entries replaced."""
    from safetensors.numpy import load, save

    meta = neural.Network.from_bytes(data).metadata
    tensors = load(data)
    tensors["layers.0.weight"] = tensors["layers.0.weight"].copy()
    tensors["layers.0.weight"][0, 0] += weight_delta
    return bytes(save(tensors, metadata={**meta, **metadata}))


def test_a_changed_weight_fails_the_model_hash(small_model: neural.Network, tmp_path) -> None:
    import struct

    from safetensors.numpy import load, save

    from hopper.neural.network import model_hash

    good = small_model.to_bytes()
    (length,) = struct.unpack_from("<Q", good)
    begin = json.loads(good[8 : 8 + length])["layers.0.weight"]["data_offsets"][0]
    flipped = bytearray(good)
    flipped[8 + length + begin] ^= 0x01  # the lowest mantissa byte: still a finite weight
    (tmp_path / "flip.safetensors").write_bytes(bytes(flipped))
    with pytest.raises(ModelFileError, match=r"flip\.safetensors: model_hash .* does not match"):
        neural.Network.load(tmp_path / "flip.safetensors")
    with pytest.raises(ModelFileError, match="model_hash"):
        neural.Network.from_bytes(bytes(flipped))
    # A weight changed and the hash recomputed is a consistent (different) net.
    changed = _rewritten(good, 0.5)
    with pytest.raises(ModelFileError, match="model_hash"):
        neural.Network.from_bytes(changed)
    rehashed = neural.Network.from_bytes(_rewritten(good, 0.5, model_hash=model_hash(load(changed))))
    x = np.array([[0.1, 0.0, 0.2]])
    assert rehashed.predict(x)[0] != small_model.predict(x)[0]
    # A float32 file hashes as its float64 copy, the form `to_bytes` writes.
    single = {name: v.astype(np.float32) for name, v in load(good).items()}
    meta = {**small_model.metadata, "model_hash": model_hash(single)}
    from_single = neural.Network.from_bytes(bytes(save(single, metadata=meta)))
    neural.Network.from_bytes(from_single.to_bytes())
    # The saved file and the shipped nets pass.
    small_model.save(tmp_path / "net.safetensors")
    assert neural.Network.load(tmp_path / "net.safetensors").metadata["model_hash"] == model_hash(load(good))
    assert neural.SHIPPED_NETS == ("default", "default-stroke")
    for name, variable in zip(neural.SHIPPED_NETS, ("duty", "stroke"), strict=True):
        net = neural.Network.load(name)
        assert (net.control_variable, net.source) == (variable, f"the shipped net {name!r}")
    # A name that is no shipped net is read as a path, and the error lists the shipped ones.
    shipped = r"no model file at paper \(nets shipped: \['default', 'default-stroke'\]"
    with pytest.raises(ModelFileError, match=shipped):
        neural.Network.load("paper")


def test_a_net_of_another_parameter_set_warns_of_the_params_hash(
    small_model: neural.Network, tmp_path
) -> None:
    good = small_model.to_bytes()
    with pytest.warns(ModelMismatchWarning, match=r"params_hash .* 'default'"):
        neural.Network.from_bytes(_rewritten(good, params_hash="0123456789abcdef"))
    # A preset file that is not here cannot be checked: the net still loads.
    elsewhere = _rewritten(good, preset=str(tmp_path / "gone.toml"), params_hash="0123456789abcdef")
    assert neural.Network.from_bytes(elsewhere).metadata["preset"].endswith("gone.toml")
    # A preset file that is here is checked against its contents.
    preset = tmp_path / "robot.toml"
    preset.write_text(hopper.Params.default().to_toml())
    ok = _rewritten(good, preset=str(preset), params_hash=neural.params_hash(hopper.Params.default()))
    neural.Network.from_bytes(ok)
    preset.write_text(hopper.Params.default().replace(body_mass_kg=1.5).to_toml())
    with pytest.warns(ModelMismatchWarning, match="params_hash"):
        neural.Network.from_bytes(ok)


def _run(params: hopper.Params, control: NeuroPD | PD) -> dict[str, np.ndarray]:
    hops = FIG7_SCHEDULE[-1][0] + 8
    return hopper.simulate(params, hops=hops, control=control, control_variable="duty").hops


def test_shipped_neuro_pd_settles_faster_than_pd() -> None:
    params = hopper.Params.default()
    net = neural.Network.load("default")
    assert net.layer_sizes == [4, 15, 1] and net.control_variable == "duty"
    assert net.inputs == ["apex_m", "previous_apex_m", "previous_control", "target_apex_m"]
    neuro = step_responses(_run(params, NeuroPD(setpoint=FIG7_SCHEDULE, kp=1.0, kd=0.5, initial=0.5)))
    pd = step_responses(_run(params, PD(setpoint=FIG7_SCHEDULE, kp=2.0, kd=2.0, initial=0.5)))
    after_steps = [n for n in neuro.hops_to_settle[1:]]
    assert None not in after_steps
    assert np.median(after_steps) <= 2
    assert np.median(after_steps) < np.median([n for n in pd.hops_to_settle[1:] if n is not None])


@pytest.mark.slow
def test_neuro_pd_settles_perturbed_robots_within_three_hops(tmp_path) -> None:
    """Fig 7's steps on 200 robots +-10 % (the step Monte-Carlo of `hopper reproduce`): the
    paper's Neuro-PD settles within 3 hops at the 95th percentile (it took 8 with the net of the
    nominal robot alone, which cannot tell a strong robot from a weak one, and a PD hand-off that
    counted a weak robot's hops at full duty against the net)."""
    from hopper.reproduce import step_monte_carlo

    counts = step_monte_carlo(hopper.Params.default(), tmp_path, 200, 0)["counts"]
    p95 = {name: np.percentile(np.where(np.isfinite(h), h, np.inf), 95) for name, h in counts.items()}
    assert np.median(counts["Neuro-PD (paper)"]) <= 2, p95
    assert p95["Neuro-PD (paper)"] <= 3, p95
    assert p95["Neuro-PD + RLS"] <= 3 and p95["net feed-forward + PD"] <= 3, p95
    assert p95["PD"] >= 4, p95


@pytest.mark.parametrize("mode", ["on_change", "feedforward"])
def test_adaptation_reduces_the_error_on_a_plant_unlike_the_training_one(mode: str) -> None:
    """A robot 20 % heavier than the net's, a new set-point every 4 hops: over hops 20-40 the
    RLS-adapted Neuro-PD is off by less than half as much as the fixed one."""
    p = hopper.Params.default()
    off = p.replace(body_mass_kg=p.body_mass_kg * 1.2)
    targets = np.random.default_rng(3).uniform(0.08, 0.2, 10)
    schedule = [(4 * i, float(h)) for i, h in enumerate(targets)]
    kp, kd = (1.0, 0.5) if mode == "on_change" else (2.0, 0.0)
    errors = {}
    for name, adapt in (("fixed", None), ("rls", RLS())):
        law = NeuroPD(setpoint=schedule, kp=kp, kd=kd, initial=0.5, mode=mode, adapt=adapt)
        h = hopper.simulate(off, hops=40, control=law, control_variable="duty").hops
        errors[name] = float(np.mean(np.abs(h["apex_foot_height_m"] - h["setpoint_m"])[20:]))
    assert errors["rls"] < 0.5 * errors["fixed"], errors


@pytest.mark.parametrize("mode", ["feedforward", "on_change"])
def test_no_steady_offset_on_a_mismatched_plant(mode: str) -> None:
    p = hopper.Params.default()
    off = p.replace(body_mass_kg=p.body_mass_kg * 1.2)
    h = hopper.simulate(
        off,
        hops=25,
        control=NeuroPD(setpoint=0.15, kp=2.0, kd=0.0, mode=mode, initial=0.5),
        control_variable="duty",
    ).hops
    assert abs(h["apex_foot_height_m"][-1] - 0.15) < 2e-3


def test_a_dataset_randomises_the_sliding_friction_only_while_it_stays_below_the_static() -> None:
    # default: static 4 N, sliding 3 N. At +-10 % the ranges stay apart (3.6 > 3.3 N), at +-20 %
    # they would overlap (3.2 < 3.6 N): the sliding friction is then left at its value.
    assert "dynamic_friction_n" in neural.dataset_spec(2, randomise=0.1)["random"]
    wide = neural.dataset_spec(2, randomise=0.2)["random"]
    assert "dynamic_friction_n" not in wide and "static_friction_n" in wide


def test_the_hold_control_keeps_each_apex_height() -> None:
    # The control that holds an apex, interpolated on the one-hop map's crossing with the
    # diagonal: one hop with it from that apex comes back to it (to 1e-6 m on the default robot).
    from hopper.neural.evaluate import _hold_and_reach

    heights = np.linspace(0.05, 0.22, 9)
    params = hopper.Params.default()
    hold, _, _ = _hold_and_reach(params, heights, "duty")
    held = np.isfinite(hold)
    assert held.sum() >= 8
    runs = hopper.simulate_many(
        [params] * int(held.sum()),
        hops=1,
        control=hold[held][:, None],
        control_variable="duty",
        initial_foot_height_m=heights[held].tolist(),
    )
    reached = np.array([r.hops["apex_foot_height_m"][0] for r in runs])
    np.testing.assert_allclose(reached, heights[held], atol=1e-5)


def test_closed_loop_error_is_the_reached_apex_minus_the_target(monkeypatch: pytest.MonkeyPatch) -> None:
    from hopper.control import control_limits
    from hopper.neural.evaluate import closed_loop_error

    # A net that always pressurises at the top of the range (the lowest apex): it falls short.
    params = hopper.Params.default()
    net = neural.Network.load("default-stroke")
    top = control_limits(params, "stroke")[1]
    monkeypatch.setattr(net, "predict", lambda values: np.full(len(values["apex_m"]), top))
    targets = np.array([0.165, 0.17, 0.175])  # one hop from 0.15 m reaches 0.161-0.178 m
    error = closed_loop_error(net, params, starts_m=[0.15], targets_m=targets).error_m[0]
    reached = hopper.simulate(params, hops=1, control=top, initial_foot_height_m=0.15).hops[
        "apex_foot_height_m"
    ]
    inside = np.isfinite(error)
    assert inside.all()
    np.testing.assert_allclose(error[inside], reached[0] - targets[inside], atol=1e-9)
    assert (error[inside] < 0).all()


def test_closed_loop_error_of_the_shipped_net_is_small() -> None:
    from hopper.neural.evaluate import closed_loop_error

    summary = closed_loop_error(neural.Network.load("default"), hopper.Params.default()).summary()
    assert summary["reachable"] > 0.5
    assert summary["median_abs_m"] < 2e-3, summary


def test_cli_dataset_and_train(tmp_path, capsys) -> None:
    from hopper.cli import main

    assert (
        main(["dataset", "--out", str(tmp_path / "d"), "--runs", "60", "--hops", "6", "--quiet", "--json"])
        == 0
    )
    assert json.loads(capsys.readouterr().out)["hops"] == 360
    out = tmp_path / "m.safetensors"
    args = ["train", str(tmp_path / "d"), "--out", str(out), "--epochs", "5", "--quiet", "--json"]
    assert main(args) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["epochs"] == 5 and np.isfinite(metrics["rmse_test"])
    assert neural.Network.load(out).control_variable == "stroke"
    from safetensors.numpy import load_file

    standard = load_file(str(out))
    assert main([*args, "--scaling", "minmax"]) == 0
    capsys.readouterr()
    assert not np.allclose(load_file(str(out))["input_std"], standard["input_std"])
    with pytest.raises(SystemExit) as exit_info:
        main(["train", str(tmp_path / "d"), "--out", str(out), "--method", "sgd"])
    assert exit_info.value.code == 2
    assert main(["train", str(tmp_path / "missing"), "--out", str(out)]) == 2


def test_a_dataset_made_with_a_relative_parameter_file_trains_from_anywhere(
    tmp_path, capsys, monkeypatch
) -> None:
    from hopper.cli import main

    (tmp_path / "robots").mkdir()
    (tmp_path / "robots" / "robot.toml").write_text('base = "default"\nbody_mass_kg = 1.4\n')
    monkeypatch.chdir(tmp_path)
    args = [
        "dataset",
        "--out",
        "d",
        "--runs",
        "20",
        "--hops",
        "4",
        "--params",
        "robots/robot.toml",
        "--quiet",
    ]
    assert main(args) == 0
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    capsys.readouterr()
    assert main(["train", "../d", "--out", "m.safetensors", "--epochs", "2", "--quiet", "--json"]) == 0
    assert "closed_loop" in json.loads(capsys.readouterr().out)
    # The dataset stores its robot's values: the file may go, the net still names that robot.
    (tmp_path / "robots" / "robot.toml").unlink()
    assert main(["train", "../d", "--out", "m2.safetensors", "--epochs", "2", "--quiet"]) == 0
    heavier = hopper.Params.default().replace(body_mass_kg=1.4)
    assert neural.training_arrays("../d").params() == heavier


def test_an_unfinished_dataset_is_not_trained_on(tmp_path) -> None:
    from hopper.neural.data import dataset_spec, make_dataset

    out = tmp_path / "d"
    make_dataset(out, dataset_spec(runs=40, hops=3, chunk_runs=10), quiet=True)
    (out / "part-000002.parquet").unlink()  # as an interrupted run leaves it
    with pytest.raises(ParameterError, match=r"is not finished .*hopper dataset \.\.\. --resume") as info:
        neural.training_arrays(out)
    assert info.value.name == "source"


def test_training_inputs_are_named_once_each(tmp_path) -> None:
    with pytest.raises(ParameterError, match=r"inputs: \['apex_m'\] named more than once") as info:
        neural.training_arrays(tmp_path, ("apex_m", "apex_m"))
    assert info.value.name == "inputs"


def test_dataset_control_range(tmp_path) -> None:
    from hopper import sweep
    from hopper.cli import main

    out = tmp_path / "d"
    args = ["dataset", "--out", str(out), "--runs", "10", "--hops", "3", "--control-variable", "duty"]
    assert main([*args, "--control-range", "0.5,0.9", "--quiet"]) == 0
    controls = sweep.read(out).column("control").to_numpy()
    assert controls.min() >= 0.5 and controls.max() <= 0.9
    assert main([*args, "--control-range", "0.5", "--quiet"]) == 2


def test_a_control_range_outside_the_actuator_limits_is_rejected(tmp_path, capsys) -> None:
    from hopper.cli import main

    # Stroke control: the default preset's limits are 0.12-0.145 m.
    for control_range, variable in [((0.5, 0.9), None), ((0.1, 0.14), "stroke"), ((0.5, 1.2), "duty")]:
        with pytest.raises(ParameterError, match="control_range") as info:
            neural.dataset_spec(3, control_range=control_range, control_variable=variable)
        assert info.value.name == "control_range"
    for bad in [(0.14, 0.13), (0.13, float("nan"))]:
        with pytest.raises(ParameterError, match="LOW < HIGH"):
            neural.dataset_spec(3, control_range=bad)
    spec = neural.dataset_spec(3, control_range=(0.125, 0.14))
    assert spec["random_controls"] == {"low": 0.125, "high": 0.14}
    out = tmp_path / "d"
    assert main(["dataset", "--out", str(out), "--runs", "3", "--control-range", "0.5,0.9", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "control_range" in err and "0.145" in err
    assert not out.exists()


@pytest.mark.parametrize("where", ["missing-folder", "a-folder", "a-pt-name"])
def test_train_checks_the_output_before_training(
    tmp_path, capsys, monkeypatch: pytest.MonkeyPatch, where: str
) -> None:
    from hopper.cli import main

    def never(*args: object, **kwargs: object) -> None:
        raise AssertionError("trained although the weights could not be written")

    monkeypatch.setattr(neural, "training_arrays", never)
    monkeypatch.setattr(neural, "train", never)
    out = {
        "missing-folder": tmp_path / "nonexistent" / "x.safetensors",
        "a-folder": tmp_path,
        "a-pt-name": tmp_path / "x.pt",  # the file would be safetensors under torch's suffix
    }[where]
    assert main(["train", str(tmp_path / "data"), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hopper: error: --out:") and len(err.splitlines()) == 1, err


# Input validation: a bad argument is a ParameterError (or, for a file, a ModelFileError) naming it.


@pytest.fixture(scope="module")
def shipped() -> neural.Network:
    return neural.Network.load("default")


def _row(net: neural.Network, **values: float) -> np.ndarray:
    return np.array([[values.get(name, 0.1) for name in net.inputs]])


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
@pytest.mark.parametrize("column", [0, -1])
def test_predict_rejects_non_finite_inputs_naming_the_feature(
    shipped: neural.Network, bad: float, column: int
) -> None:
    x = np.vstack([_row(shipped), _row(shipped)])
    x[1, column] = bad
    feature = shipped.inputs[column]
    with pytest.raises(ParameterError, match=f"inputs: {feature} is not finite at row 1") as info:
        shipped.predict(x)
    assert info.value.name == "inputs"
    values = {name: [0.1, 0.1] for name in shipped.inputs}
    values[feature] = [0.1, bad]
    with pytest.raises(ParameterError, match=f"{feature} is not finite at row 1"):
        shipped.predict(values)


@pytest.mark.parametrize(
    ("inputs", "match"),
    [
        (np.zeros((2, 2, 3)), r"shape \(n, \d\) of apex_m"),
        (None, r"shape \(n, \d\) of apex_m"),
        ("x", r"shape \(n, \d\) of apex_m"),
        (np.zeros((2, 7)), r"expected \d columns"),
        ({"apex_m": [0.1]}, "missing"),
        ("STRING-COLUMN", "apex_m must be an array of numbers"),
        ("RAGGED", "differ in length"),
    ],
)
def test_predict_names_a_wrong_shape(shipped: neural.Network, inputs, match: str) -> None:
    if isinstance(inputs, str) and inputs == "STRING-COLUMN":
        inputs = {name: ["x"] if name == "apex_m" else [0.1] for name in shipped.inputs}
    elif isinstance(inputs, str) and inputs == "RAGGED":
        inputs = {name: [0.1, 0.2] if name == "apex_m" else [0.1] for name in shipped.inputs}
    with pytest.raises(ParameterError, match=match) as info:
        shipped.predict(inputs)
    assert info.value.name == "inputs"


def test_predict_keeps_its_valid_forms(shipped: neural.Network) -> None:
    x = np.vstack([_row(shipped, target_apex_m=0.12), _row(shipped, target_apex_m=0.15)])
    u = shipped.predict(x)
    assert u.shape == (2,) and np.all(np.isfinite(u))
    np.testing.assert_array_equal(shipped.predict(x[0]), u[:1])
    np.testing.assert_array_equal(shipped.predict({n: x[:, i] for i, n in enumerate(shipped.inputs)}), u)
    assert shipped.predict(np.zeros((0, len(shipped.inputs)))).shape == (0,)


@pytest.mark.parametrize(
    ("args", "kwargs", "name"),
    [
        ((2,), {"hops": 3, "randomise": float("nan")}, "randomise"),
        ((2,), {"randomise": -1.0}, "randomise"),
        ((2,), {"randomise": 1.0}, "randomise"),
        ((2,), {"randomise": "x"}, "randomise"),
        (("x",), {}, "runs"),
        ((None,), {}, "runs"),
        ((0,), {}, "runs"),
        ((2.5,), {}, "runs"),
        ((2,), {"hops": "x"}, "hops"),
        ((2,), {"hops": 1}, "hops"),
        ((2,), {"seed": -1}, "seed"),
        ((2,), {"control_range": 0.5}, "control_range"),
        ((2,), {"control_range": (0.12,)}, "control_range"),
        ((2,), {"control_range": ("a", "b")}, "control_range"),
        ((2,), {"base": None}, "base"),
        ((2,), {"fields": ["body_mas_kg"], "randomise": 0.1}, "fields"),
        ((2,), {"max_initial_height_m": float("nan")}, "max_initial_height_m"),
        ((2,), {"max_initial_height_m": 0.0}, "max_initial_height_m"),
        ((2,), {"chunk_runs": "x"}, "chunk_runs"),
    ],
)
def test_bad_dataset_spec_arguments_are_named(args: tuple, kwargs: dict, name: str) -> None:
    with pytest.raises(ParameterError, match=name) as info:
        neural.dataset_spec(*args, **kwargs)
    assert info.value.name == name


def test_dataset_spec_randomises_within_the_unit_width() -> None:
    spec = neural.dataset_spec(2, randomise=0.1, fields=["body_mass_kg"])
    assert spec["random"] == {"body_mass_kg": {"dist": "relative", "width": 0.1}}
    assert "random" not in neural.dataset_spec(2, randomise=0)
    assert neural.dataset_spec(2, randomise=0.2, fields="leg_mass_kg")["random"].keys() == {"leg_mass_kg"}


def test_bad_arguments_of_the_training_helpers_are_named(shipped: neural.Network) -> None:
    from hopper.neural.evaluate import closed_loop_error

    p = hopper.Params.default()
    for source in [None, 1, [1, 2]]:
        with pytest.raises(ParameterError, match="source") as info:
            neural.training_arrays(source)
        assert info.value.name == "source"
    with pytest.raises(ParameterError, match="control_variable"):
        neural.training_arrays(_table(), control_variable="force")
    with pytest.raises(ParameterError, match="network") as info:
        closed_loop_error(None, p)  # type: ignore[arg-type]
    assert info.value.name == "network"
    with pytest.raises(ParameterError, match="params"):
        closed_loop_error(shipped, None)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="starts_m"):
        closed_loop_error(shipped, p, starts_m=[float("nan")])
    with pytest.raises(ParameterError, match="targets_m"):
        closed_loop_error(shipped, p, targets_m=[[0.1]])
    with pytest.raises(ParameterError, match="threads"):
        closed_loop_error(shipped, p, threads="x")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="params") as info:
        neural.params_hash(None)  # type: ignore[arg-type]
    assert info.value.name == "params"


def test_loading_something_that_is_not_a_model_file_is_named(shipped: neural.Network, tmp_path) -> None:
    for source in [None, 1, ""]:
        with pytest.raises(ParameterError, match="source") as info:
            neural.Network.load(source)  # type: ignore[arg-type]
        assert info.value.name == "source"
    for folder in [tmp_path, str(tmp_path)]:
        with pytest.raises(ModelFileError, match="is a folder, not a model file"):
            neural.Network.load(folder)
    for data in ["x", None, [1, 2]]:
        with pytest.raises(ParameterError, match="data") as info:
            neural.Network.from_bytes(data)  # type: ignore[arg-type]
        assert info.value.name == "data"
    good = shipped.to_bytes()
    for data in [bytearray(good), memoryview(good)]:
        assert neural.Network.from_bytes(data).layer_sizes == shipped.layer_sizes  # type: ignore[arg-type]


# Validation of training's arguments: settings, data, LM's arguments, the CLI's --hidden.


def test_split_may_be_any_three_element_array(small_data: neural.TrainingData) -> None:
    for split in [np.array([0.7, 0.15, 0.15]), [0.7, 0.15, 0.15], (0.7, 0.15, 0.15)]:
        settings = TrainSettings(split=split, epochs=1)  # type: ignore[arg-type]
        settings.validate()
        model = neural.train(small_data, settings, progress=False)
        assert model.metrics["epochs"] == 1
    for bad in [np.array([0.5, 0.5]), np.array([[0.7, 0.15, 0.15]]), np.array([True, False, False])]:
        with pytest.raises(ParameterError, match="split") as info:
            TrainSettings(split=bad).validate()  # type: ignore[arg-type]
        assert info.value.name == "split"


def test_numpy_integers_in_the_settings_train_and_serialise(
    small_data: neural.TrainingData, tmp_path
) -> None:
    settings = TrainSettings(hidden=(np.int64(4),), epochs=np.int64(3), seed=np.int64(3))  # type: ignore[arg-type]
    model = neural.train(small_data, settings, progress=False)
    assert model.metrics["hidden"] == [4] and type(model.metrics["seed"]) is int
    json.dumps(model.metrics)
    model.save(tmp_path / "n.safetensors")
    assert neural.Network.load(tmp_path / "n.safetensors").layer_sizes == [3, 4, 1]


@pytest.mark.parametrize(
    ("hidden", "method", "match"),
    [
        ((100000,), "adam", "4096"),
        ((10**9,), "lm", "4096"),
        ((15,) * 200, "adam", "16"),
        ((200, 200), "lm", "10000"),
        ((2000,), "lm", "10001 weights"),  # 4 * 2000 + 2001 with 3 inputs
    ],
)
def test_absurd_net_sizes_are_refused(
    small_data: neural.TrainingData, hidden: tuple[int, ...], method: str, match: str
) -> None:
    with pytest.raises(ParameterError, match=match) as info:
        neural.train(small_data, TrainSettings(hidden=hidden, method=method), progress=False)
    assert info.value.name == "hidden"
    # Within the caps: a wide net for the gradient methods is accepted.
    TrainSettings(hidden=(4096,) * 16, method="adam").validate()


def test_lm_weight_cap_counts_the_inputs(small_data: neural.TrainingData) -> None:
    # 1 input: 2w + (w + 1) = 10000 for w = 3333, within the cap; 3 inputs: 4w + (w + 1) above it.
    TrainSettings(hidden=(3333,)).validate()
    with pytest.raises(ParameterError, match="hidden") as info:
        neural.train(small_data, TrainSettings(hidden=(3333,), epochs=1), progress=False)
    assert info.value.name == "hidden"


def test_train_needs_train_settings_and_training_data(small_data: neural.TrainingData) -> None:
    for settings in [{"epochs": 3}, "lm", 5]:
        with pytest.raises(ParameterError, match="settings") as info:
            neural.train(small_data, settings, progress=False)
        assert info.value.name == "settings"
    for data in [None, small_data.x]:
        with pytest.raises(ParameterError, match="data") as info:
            neural.train(data, TrainSettings(epochs=1), progress=False)  # type: ignore[arg-type]
        assert info.value.name == "data"


def _changed(d: neural.TrainingData, **fields: object) -> neural.TrainingData:
    import dataclasses

    return dataclasses.replace(d, **fields)  # type: ignore[arg-type]


def test_bad_training_data_is_named_before_training(small_data: neural.TrainingData) -> None:
    d = small_data
    x_nan = d.x.copy()
    x_nan[3, 1] = np.nan
    y_nan = d.y.copy()
    y_nan[0] = np.inf
    for data, match in [
        (_changed(d, x=d.x.tolist(), y="abc"), "data.y"),
        (_changed(d, y=d.y[:-1]), "one row per sample"),
        (_changed(d, run=d.run[:-2]), "one row per sample"),
        (_changed(d, x=x_nan), "data.x holds NaN"),
        (_changed(d, y=y_nan), "data.y holds NaN"),
        (_changed(d, x=d.x[:, :2]), "column"),
        (_changed(d, x=d.x[:, 0]), "data.x must be a 2-D"),
        (_changed(d, control_variable="force"), "control_variable"),
        (_changed(d, inputs=("apex_speed", "a", "b")), "data.inputs"),
        (_changed(d, x=d.x.astype(str)), "data.x"),
    ]:
        with pytest.raises(ParameterError, match=match) as info:
            neural.train(data, TrainSettings(epochs=1), progress=False)
        assert info.value.name == "data"
    # float32 arrays and lists are harmless: they become float64.
    converted = _changed(d, x=d.x.astype(np.float32), y=d.y.astype(np.float32).tolist())
    assert neural.train(converted, TrainSettings(epochs=1), progress=False).metrics["epochs"] == 1
    assert (
        neural.train(converted, TrainSettings(epochs=1, method="adam"), progress=False).metrics["epochs"] == 1
    )


def test_epoch_limit_and_string_fields_are_checked_first() -> None:
    for settings, name in [
        (TrainSettings(method="bogus"), "method"),
        (TrainSettings(epochs=0), "epochs"),
        (TrainSettings(method=np.array([1, 2])), "method"),  # type: ignore[arg-type]
        (TrainSettings(scaling=np.array(["a", "b"])), "scaling"),  # type: ignore[arg-type]
    ]:
        with pytest.raises(ParameterError, match=name) as info:
            _ = settings.epoch_limit
        assert info.value.name == name
    assert TrainSettings().epoch_limit == 1750 and TrainSettings(method="adam", epochs=7).epoch_limit == 7


def test_bad_lm_arguments_are_named() -> None:
    w = _net([2, 3, 1], 1)
    x = torch.zeros(8, 2, dtype=torch.float64)
    t = torch.zeros(8, dtype=torch.float64)
    nan_w = [(w[0][0].clone(), w[0][1]), w[1]]
    nan_w[0][0][0, 0] = float("nan")
    nan_x = x.clone()
    nan_x[2, 1] = float("nan")
    cases: list[tuple[tuple, dict, str]] = [
        ((nan_w, x, t), {}, "weights"),
        (([], x, t), {}, "weights"),
        ((None, x, t), {}, "weights"),
        (([(w[0][0], w[0][1][:2]), w[1]], x, t), {}, "weights"),
        (([w[0]], x, t), {}, "weights"),  # 3 outputs, not one
        ((w, nan_x, t), {}, "x"),
        ((w, x.numpy(), t), {}, "x"),
        ((w, None, t), {}, "x"),
        ((w, torch.zeros(8, 3, dtype=torch.float64), t), {}, "x"),
        ((w, x, t[:, None]), {}, "t"),
        ((w, x, t.numpy()), {}, "t"),
        ((w, x, t, x[:, :1], t), {}, "x_val"),
        ((w, x, t, x, None), {}, "t_val"),
        ((w, x, t), {"settings": {"epochs": 3}}, "settings"),
        ((w, x, t), {"settings": None}, "settings"),
        ((w, x, t), {"callback": 3}, "callback"),
        ((_net([2, 200, 60, 1], 1), x, t), {}, "weights"),  # above the LM weight cap
    ]
    for args, kwargs, name in cases:
        with pytest.raises(ParameterError, match=name) as info:
            lm.levenberg_marquardt(*args, **kwargs)
        assert info.value.name == name, (name, info.value)


def test_cli_hidden_must_be_comma_separated_widths(tmp_path, capsys) -> None:
    from hopper.cli import main

    for bad in ["15,", "a", "0", "15,-2", ""]:
        with pytest.raises(SystemExit) as exit_info:
            main(["train", str(tmp_path / "d"), "--out", str(tmp_path / "m.safetensors"), "--hidden", bad])
        assert exit_info.value.code == 2
        assert "argument --hidden:" in capsys.readouterr().err
    from hopper.cli_neural import _hidden

    assert _hidden("15") == (15,) and _hidden("32, 32") == (32, 32)


# --- the shared argument checks: bools refused, exact numbers taken, options named -------------


def test_predict_refuses_bools_in_both_forms(shipped: neural.Network) -> None:
    # np.asarray(True, dtype=float) is 1.0: before the shared check a bool passed as an input.
    x = _row(shipped)
    flags = np.ones_like(x, dtype=bool)
    with pytest.raises(ParameterError, match="inputs must be an array of real numbers") as info:
        shipped.predict(flags)
    assert info.value.name == "inputs"
    with pytest.raises(ParameterError, match="inputs must be an array of real numbers") as info:
        shipped.predict([[True] * len(shipped.inputs)])
    assert info.value.name == "inputs"
    first = shipped.inputs[0]
    columns: dict[str, object] = {name: [0.1] for name in shipped.inputs}
    columns[first] = [True]
    with pytest.raises(ParameterError, match=f"inputs: {first} must be an array of numbers") as info:
        shipped.predict(columns)
    assert info.value.name == "inputs"


def test_predict_takes_exact_numbers_and_scalar_columns(shipped: neural.Network) -> None:
    from decimal import Decimal
    from fractions import Fraction

    x = _row(shipped)  # 0.1 everywhere
    u = shipped.predict(x)
    np.testing.assert_array_equal(shipped.predict([[Fraction(1, 10)] * len(shipped.inputs)]), u)
    np.testing.assert_array_equal(shipped.predict({name: Decimal("0.1") for name in shipped.inputs}), u)
    single = np.float32(0.1)  # a NumPy scalar column: its float64 value, one row
    widened = shipped.predict(np.full_like(x, float(single)))
    np.testing.assert_array_equal(shipped.predict({name: single for name in shipped.inputs}), widened)
    np.testing.assert_array_equal(shipped.predict(x.astype(np.float32)), widened)


@pytest.mark.parametrize(
    ("kwargs", "name", "match"),
    [
        ({"starts_m": [True]}, "starts_m", "real numbers"),
        ({"targets_m": np.array([True, False])}, "targets_m", "real numbers"),
        ({"starts_m": []}, "starts_m", "non-empty 1-D"),
        ({"starts_m": 0.1}, "starts_m", "non-empty 1-D"),
        ({"targets_m": [0.1, float("inf")]}, "targets_m", "finite, got inf at index 1"),
        ({"starts_m": [0.1, -0.01]}, "starts_m", ">= 0"),
    ],
)
def test_closed_loop_error_names_bad_heights(shipped: neural.Network, kwargs, name: str, match: str) -> None:
    from hopper.neural.evaluate import closed_loop_error

    with pytest.raises(ParameterError, match=match) as info:
        closed_loop_error(shipped, hopper.Params.default(), **kwargs)
    assert info.value.name == name


def test_closed_loop_error_takes_exact_heights() -> None:
    from decimal import Decimal
    from fractions import Fraction

    from hopper.neural.evaluate import _heights

    np.testing.assert_array_equal(_heights("starts_m", [Fraction(1, 10), Decimal("0.2"), 0]), [0.1, 0.2, 0.0])
    np.testing.assert_array_equal(_heights("starts_m", None), np.linspace(0.05, 0.22, 9))


@pytest.mark.parametrize(
    ("field", "value", "options"),
    [
        ("method", "sgd", "'lm', 'adam', 'lbfgs'"),
        ("method", None, "'lm', 'adam', 'lbfgs'"),
        ("scaling", "zscore", "'standard', 'minmax'"),
        ("scaling", 1, "'standard', 'minmax'"),
    ],
)
def test_train_settings_name_an_unknown_option(field: str, value, options: str) -> None:
    with pytest.raises(ParameterError, match=f"{field} must be one of {options}") as info:
        TrainSettings(**{field: value}).validate()
    assert info.value.name == field


# --- trainlm semantics, pinned against the field notes ("Levenberg-Marquardt the way trainlm does it").


def _noisy_problem(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """`n` samples of two inputs in [-2, 2] and a smooth target with noise, seeded."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, 2, dtype=torch.float64, generator=g) * 4 - 2
    noise = torch.randn(n, dtype=torch.float64, generator=g)
    t = torch.sin(x[:, 0]) * torch.cos(0.5 * x[:, 1]) + 0.05 * noise
    return x, t


def test_the_damped_step_gets_the_sum_of_jtj_over_samples_not_a_mean(monkeypatch: pytest.MonkeyPatch) -> None:
    """trainlm's J^T J and J^T e are SUMS over the samples: with a mean, mu = 1e-3 would damp
    n times harder. The first damped step of a 2-4-1 net on 3,000 samples gets mu = 1e-3 and
    exactly J.T @ J and J.T @ (y - t) of the Jacobian from `lm.jacobian` (which is checked
    against autograd), and the weights after the first epoch are the closed-form damped step."""
    n = 3000
    x, t = _noisy_problem(n, 11)
    start = _net([2, 4, 1], 12)
    calls: list[tuple[torch.Tensor, torch.Tensor, float]] = []
    damped_step = lm._damped_step

    def spy(jtj: torch.Tensor, jte: torch.Tensor, mu: float, eye: torch.Tensor) -> torch.Tensor | None:
        calls.append((jtj.clone(), jte.clone(), mu))
        return damped_step(jtj, jte, mu, eye)

    monkeypatch.setattr(lm, "_damped_step", spy)
    result = lm.levenberg_marquardt(start, x, t, settings=lm.LMSettings(epochs=1, chunk=512))
    assert len(result.history) == 1, result.stop_reason
    y, j = lm.jacobian(start, x)
    jtj, jte = j.T @ j, j.T @ (y - t)
    first_jtj, first_jte, first_mu = calls[0]
    assert first_mu == 1e-3
    torch.testing.assert_close(first_jtj, jtj, rtol=1e-10, atol=1e-10 * float(jtj.abs().max()))
    torch.testing.assert_close(first_jte, jte, rtol=1e-10, atol=1e-10 * float(jte.abs().max()))
    # The sum, not the mean: its trace grows with n (a mean's would be n times smaller).
    assert float(torch.trace(first_jtj)) > 0.1 * n
    # The accepted trial (the last of the epoch): w1 = w0 - (J^T J + mu I)^-1 J^T e, mu then x0.1.
    accepted_mu = calls[-1][2]
    assert result.history[0]["mu"] == pytest.approx(accepted_mu * 0.1, rel=1e-15)
    p = jtj.shape[0]
    damped = jtj + accepted_mu * torch.eye(p, dtype=torch.float64)
    expected = lm._flatten(start) - torch.linalg.solve(damped, jte)
    torch.testing.assert_close(lm._flatten(result.weights), expected, rtol=1e-8, atol=1e-10)
    # The training MSE recorded is that of those weights.
    mse = float(torch.mean((lm.forward(result.weights, x) - t) ** 2))
    assert result.history[0]["mse"] == pytest.approx(mse, rel=1e-12)


def test_failed_trials_reuse_the_epochs_normal_equations(monkeypatch: pytest.MonkeyPatch) -> None:
    """trainlm forms J^T J once per epoch: a failed trial raises mu x10 and solves again with the
    same matrix, it does not recompute the Jacobian. Every damped step of an epoch gets the very
    tensors `_normal_equations` returned for it, with mu rising x10 from trial to trial."""
    x, t = _noisy_problem(1000, 13)
    formed: list[tuple[torch.Tensor, torch.Tensor]] = []
    trials: list[tuple[int, torch.Tensor, torch.Tensor, float]] = []
    normal_equations, damped_step = lm._normal_equations, lm._damped_step

    def spy_normal(*args, **kwargs):  # type: ignore[no-untyped-def]
        out = normal_equations(*args, **kwargs)
        formed.append(out)
        return out

    def spy_step(jtj: torch.Tensor, jte: torch.Tensor, mu: float, eye: torch.Tensor) -> torch.Tensor | None:
        trials.append((len(formed) - 1, jtj, jte, mu))
        return damped_step(jtj, jte, mu, eye)

    monkeypatch.setattr(lm, "_normal_equations", spy_normal)
    monkeypatch.setattr(lm, "_damped_step", spy_step)
    settings = lm.LMSettings(epochs=40, min_grad=0.0, chunk=256)
    result = lm.levenberg_marquardt(_net([2, 4, 1], 14), x, t, settings=settings)
    assert result.stop_reason == "epochs" and len(result.history) == 40
    assert len(formed) == 40, "the normal equations must be formed once per epoch"
    per_epoch: dict[int, list[tuple[torch.Tensor, torch.Tensor, float]]] = {}
    for epoch, jtj, jte, mu in trials:
        per_epoch.setdefault(epoch, []).append((jtj, jte, mu))
    assert sorted(per_epoch) == list(range(40))
    assert any(len(v) > 1 for v in per_epoch.values()), "no trial failed: the test shows nothing"
    for epoch, steps in per_epoch.items():
        for jtj, jte, _ in steps:
            assert jtj is formed[epoch][0] and jte is formed[epoch][1]
        mus = np.array([mu for _, _, mu in steps])
        np.testing.assert_allclose(mus[1:] / mus[:-1], 10.0, rtol=1e-12)
        # The next epoch starts at the accepted mu x 0.1 (as recorded in the history).
        assert result.history[epoch]["mu"] == pytest.approx(mus[-1] * 0.1, rel=1e-15)


def test_lm_reports_the_epoch_limit_as_its_stop_reason() -> None:
    """Training that is still improving at the epoch limit stops with stop_reason "epochs", the
    history one entry per epoch, and (without validation data) the last epoch's weights."""
    x, t = _noisy_problem(500, 15)
    r = lm.levenberg_marquardt(_net([2, 4, 1], 16), x, t, settings=lm.LMSettings(epochs=3, chunk=128))
    assert r.stop_reason == "epochs"
    assert [h["epoch"] for h in r.history] == [1.0, 2.0, 3.0] and r.best_epoch == 3
    mse = float(torch.mean((lm.forward(r.weights, x) - t) ** 2))
    assert r.history[-1]["mse"] == pytest.approx(mse, rel=1e-12)
    # With validation data that keeps improving, likewise.
    xv, tv = _noisy_problem(200, 17)
    rv = lm.levenberg_marquardt(_net([2, 4, 1], 16), x, t, xv, tv, lm.LMSettings(epochs=3, chunk=128))
    assert rv.stop_reason == "epochs" and len(rv.history) == 3


def test_train_reports_the_epoch_limit_as_its_stop_reason(small_data: neural.TrainingData) -> None:
    model = neural.train(small_data, TrainSettings(epochs=2, seed=1), progress=False)
    assert model.metrics["stop_reason"] == "epochs"
    assert model.metrics["epochs"] == 2 and len(model.history) == 2


def test_the_training_forward_pass_is_tanh_hidden_and_linear_out() -> None:
    """tansig hidden layers and a purelin output: `forward`, the MSE that training minimises
    (`_evaluate`) and the output the Jacobian pass gives all equal an independent NumPy formula."""
    w = _net([3, 5, 4, 1], 18)
    g = torch.Generator().manual_seed(19)
    x = torch.rand(700, 3, dtype=torch.float64, generator=g) * 2 - 1
    t = torch.randn(700, dtype=torch.float64, generator=g)
    xn, tn = x.numpy(), t.numpy()
    (w0, b0), (w1, b1), (w2, b2) = [(a.numpy(), b.numpy()) for a, b in w]
    expected = (np.tanh(np.tanh(xn @ w0.T + b0) @ w1.T + b1) @ w2.T + b2)[:, 0]
    np.testing.assert_allclose(lm.forward(w, x).numpy(), expected, rtol=1e-12, atol=1e-12)
    y, _ = lm.jacobian(w, x, chunk=64)
    np.testing.assert_allclose(y.numpy(), expected, rtol=1e-12, atol=1e-12)
    mats, xt = lm._augmented(w), lm._inputs_t(x)
    for chunk in (64, 700, 4096):
        mse = lm._evaluate(mats, xt, t, chunk, None)
        assert mse == pytest.approx(float(np.mean((expected - tn) ** 2)), rel=1e-12)


def test_the_default_split_is_70_15_15_by_whole_runs_random_and_seeded() -> None:
    """trainlm's dividerand default, by whole runs: 100 runs of 4 hops go 70 / 15 / 15 runs to
    training / validation / test, drawn at random (not the first 70), the same for the same seed
    and different for another."""
    default = TrainSettings().split
    assert default == (0.7, 0.15, 0.15)
    runs = np.repeat(np.arange(100), 4)
    masks = split_by_run(runs, default, seed=0)
    parts = [set(runs[m].tolist()) for m in masks]
    assert [len(p) for p in parts] == [70, 15, 15]
    assert [int(m.sum()) for m in masks] == [280, 60, 60]
    assert set().union(*parts) == set(range(100)) and sum(len(p) for p in parts) == 100
    for m in masks:  # whole runs: a run's hops are all in the part or all out of it
        assert set(runs[m].tolist()).isdisjoint(runs[~m].tolist())
    assert parts[0] != set(range(70)), "the training runs must be drawn at random, not the first 70"
    # Random: the training part takes runs from all over, not one block.
    assert min(parts[0]) < 15 and max(parts[0]) >= 85 and (parts[1] | parts[2]) & set(range(70))
    again = split_by_run(runs, default, seed=0)
    assert all(np.array_equal(a, b) for a, b in zip(masks, again, strict=True))
    other = [set(runs[m].tolist()) for m in split_by_run(runs, default, seed=1)]
    assert other[0] != parts[0] and other[1] != parts[1]
    # The ids need not be 0..n-1, nor the rows grouped by run.
    shuffled = np.random.default_rng(5).permutation(runs * 7 + 3)
    parts = [set(shuffled[m].tolist()) for m in split_by_run(shuffled, default, seed=2)]
    assert [len(p) for p in parts] == [70, 15, 15]


def test_train_splits_with_the_default_fractions(small_data: neural.TrainingData) -> None:
    """`train` with the default settings puts 70/15/15 of the runs into its parts, by seed."""
    runs = np.unique(small_data.run).size
    model = neural.train(small_data, TrainSettings(epochs=1, seed=4), progress=False)
    train_m, val_m, test_m = split_by_run(small_data.run, (0.7, 0.15, 0.15), 4)
    assert model.metrics["samples"] == {
        "train": int(train_m.sum()),
        "validation": int(val_m.sum()),
        "test": int(test_m.sum()),
    }
    assert len(np.unique(small_data.run[train_m])) == round(0.7 * runs)


def test_the_default_scaling_is_the_documented_one() -> None:
    """docs/neural.md documents mean and standard deviation as the default normalisation, with
    "minmax" (trainlm's mapminmax onto [-1, 1]) as the option; the code agrees."""
    from pathlib import Path

    assert TrainSettings().scaling == "standard"
    text = " ".join((Path(__file__).parents[1] / "docs" / "neural.md").read_text().split())
    documented = "normalises every input and the output with the training split's mean and standard deviation"
    assert documented in text
    assert '`scaling="minmax"`' in text and "mapminmax" in text
