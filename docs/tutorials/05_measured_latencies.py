"""
From measured latencies to a delay model
========================================

A delay model can come from a network you measured: record latencies in seconds, turn them into
step delays with :meth:`TraceDelay.from_latencies <lazy_torchrl.delays.TraceDelay.from_latencies>`,
replay them with :class:`~lazy_torchrl.delays.TraceDelay`, or fit a bursty model,
:class:`~lazy_torchrl.delays.MarkovModulatedDelay` (a hidden "good" / "bad" network regime), whose
fit is the Baum–Welch estimator of :mod:`lazy_torchrl.hmm`. The package ships one trace: 1000 Wi-Fi
latencies drawn through two published percentiles (:mod:`lazy_torchrl.traces`). The method and
the trace's provenance are in :doc:`/latency_traces`.
"""

# %%
# Latencies to step delays
# ------------------------
#
# A state generated at time ``n·dt`` that reaches the agent ``l`` seconds later can inform the
# action of step ``n + ceil(l / dt)``: that is its delay in steps. ``dt`` is the env's control
# period, 0.04 s for ``InvertedPendulum-v5``.
import matplotlib.pyplot as plt
import torch

from lazy_torchrl import LazyRetiming, MarkovModulatedDelay, RandomDelay, TraceDelay
from lazy_torchrl.traces import WIFI_PERCENTILES_MS, wifi_latencies

latencies = wifi_latencies()  # [1000] seconds
print("published percentiles (ms):", WIFI_PERCENTILES_MS)
print("the trace's (ms):", [round(float(latencies.quantile(q)) * 1000, 1) for q in WIFI_PERCENTILES_MS])

trace = TraceDelay.from_latencies(latencies, dt=0.04)
print("o_max:", trace.o_max)
print("pmf of delays 0..3:", [round(p, 3) for p in trace.pmf()[:4].tolist()])

# %%
# Most states are one step late, a few very late: the bound ``o_max`` is 18 steps for a 94.5% majority
# of 1-step delays. A receiver with a deadline drops what comes later: ``o_max=10, beyond="lost"``
# makes those packets lost, and the lazy agent then holds its last state for them
# (``on_missing="hold"``, previous tutorial).
trace10 = TraceDelay.from_latencies(latencies, dt=0.04, o_max=10, beyond="lost")
print(f"lost with a 10-step deadline: {float((trace10.sequence < 0).float().mean()):.1%}")

# %%
# A bursty model fitted to the trace
# ----------------------------------
#
# :meth:`MarkovModulatedDelay.fit <lazy_torchrl.delays.MarkovModulatedDelay.fit>` fits a two-regime
# hidden Markov model by maximum likelihood. Regime 0 is the fastest; the transition matrix is
# sticky, so late packets come in bursts. ``fit_info`` is the fit's record
# (:class:`~lazy_torchrl.hmm.CategoricalHMMFit`).
model = MarkovModulatedDelay.fit(trace.sequence)
print("transition:\n", model.transition)
print("stationary law:", [round(p, 3) for p in model.stationary().tolist()])
print("iterations:", model.fit_info.iterations, "converged:", model.fit_info.converged)
print(f"log-likelihood: {model.fit_info.log_likelihood:.1f}")

# %%
# The fitted model's long-run pmf against the trace's histogram, and a stretch of delays drawn from
# it beside a stretch of the trace:
fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(9, 3))
steps = torch.arange(trace.o_max + 1)
ax0.bar(steps - 0.2, trace.pmf(), width=0.4, label="trace")
ax0.bar(steps + 0.2, model.pmf(), width=0.4, label="fitted model")
ax0.set_yscale("log")
ax0.set_xlabel("delay (steps)")
ax0.set_ylabel("probability")
ax0.legend()
sampled = model.sample((300,), generator=torch.Generator().manual_seed(0))
ax1.plot(trace.sequence[0, :300], label="trace", lw=0.8)
ax1.plot(sampled, label="sampled from the model", lw=0.8)
ax1.set_xlabel("state index n")
ax1.set_ylabel("delay (steps)")
ax1.legend()
fig.tight_layout()

# %%
# The fit itself is :func:`~lazy_torchrl.hmm.fit_categorical_hmm`, usable on any sequence of symbols
# (here the same delays: the same likelihood; ``MarkovModulatedDelay.fit`` then sorts the regimes by
# their mean delay and starts the chain from its stationary law):
from lazy_torchrl.hmm import fit_categorical_hmm

fit = fit_categorical_hmm(trace.sequence, n_states=2)
print(f"log-likelihood: {fit.log_likelihood:.1f}, iterations: {fit.iterations}")

# %%
# In an env
# ---------
#
# Either model is a delay model like the others: ``RandomDelay(trace)`` replays the recorded delays
# (state ``n`` of every episode gets the ``n``-th delay), ``RandomDelay(model)`` draws bursty ones.
# Under the full trace the lazy agent waits ``o_max = 18`` steps for every state; its augmented
# vector holds 18 actions.
from torchrl.envs import Compose, DoubleToFloat, GymEnv, TransformedEnv

torch.manual_seed(0)
env = TransformedEnv(GymEnv("InvertedPendulum-v5"), Compose(DoubleToFloat(), RandomDelay(model), LazyRetiming()))
print(env.observation_spec["lazy", "augmented"].shape)  # 4 + 18 x 1

# %%
# With the 10-step deadline the agent waits 10 steps and holds its last state for the 0.3% of
# packets dropped (a rollout with no force: the pendulum stays up for about 20 steps).
env = TransformedEnv(
    GymEnv("InvertedPendulum-v5"),
    Compose(DoubleToFloat(), RandomDelay(trace10), LazyRetiming(on_missing="hold")),
)
env.set_seed(0)
noop = lambda td: td.set("action", env.action_spec.zero())  # noqa: E731
td = env.rollout(30, noop)
print(td["lazy", "augmented"].shape)  # [steps, 4 + 10 x 1]
print("valid:  ", td["lazy", "valid"].squeeze(-1).int().tolist())
print("missing:", td["lazy", "missing"].squeeze(-1).int().tolist())
