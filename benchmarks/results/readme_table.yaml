# The README's results table: where each of its numbers comes from (tests/docs/test_results_tables.py).
# Sources are relative to README.md.
sources:
  o10: benchmarks/results/inverted_pendulum_o10/report/runs.csv
  o520: benchmarks/results/inverted_pendulum_o5_o20/report/runs.csv
  hc: benchmarks/results/halfcheetah_o5_100k/report/runs.csv
  hc1m: benchmarks/results/halfcheetah_o5_1m/lazy_bpql_s0_eval.csv
  t8: benchmarks/results/unordered_uninformed_inverted_pendulum/report/runs.csv
  paper: benchmarks/paper_results.csv
where: {o10: {o_max: 10, budget: 30000}, o520: {budget: 30000}, hc: {budget: 100000}, t8: {budget: 30000}}
rows:
  - cells:
      ours: mean_std o10.final_return algorithm=lazy_bpql; mean_std o10.final_return algorithm=bpql_constant
      paper: value paper.mean_return table=1 environment=InvertedPendulum-v2 o_max=10 algorithm=Lazy-BPQL; value paper.mean_return table=1 environment=InvertedPendulum-v2 o_max=10 "algorithm=BPQL (constant-delay)"
  - cells:
      ours: >-
        mean_std o520.final_return algorithm=lazy_bpql o_max=5 agent_o_max=5;
        mean_std o520.final_return algorithm=bpql_constant o_max=5;
        mean_std o520.final_return algorithm=lazy_bpql o_max=20 agent_o_max=20;
        mean_std o520.final_return algorithm=bpql_constant o_max=20
      paper: >-
        value paper.mean_return table=1 environment=InvertedPendulum-v2 o_max=5 algorithm=Lazy-BPQL; value paper.mean_return table=1 environment=InvertedPendulum-v2 o_max=5 "algorithm=BPQL (constant-delay)";
        value paper.mean_return table=1 environment=InvertedPendulum-v2 o_max=20 algorithm=Lazy-BPQL; value paper.mean_return table=1 environment=InvertedPendulum-v2 o_max=20 "algorithm=BPQL (constant-delay)"
  - cells:
      ours: mean_std hc.final_return algorithm=lazy_bpql; mean_std hc.final_return algorithm=bpql_constant
      paper: value paper.mean_return table=1 environment=HalfCheetah-v3 o_max=5 algorithm=Lazy-BPQL; value paper.mean_return table=1 environment=HalfCheetah-v3 o_max=5 "algorithm=BPQL (constant-delay)"
  - cells:
      ours: >-
        mean_std o10.score algorithm=lazy_bpql; mean_std o10.score algorithm=sac_normal;
        mean_std o10.score algorithm=sac_lazy_augmented
      paper: value paper.score table=2 environment=InvertedPendulum-v2 o_max=10 algorithm=Lazy-BPQL; skip
  - cells:
      ours: >-
        mean_std hc.score algorithm=lazy_bpql; mean_std hc.score algorithm=sac_normal;
        mean_std hc.score algorithm=sac_lazy_augmented
      paper: value paper.score table=2 environment=HalfCheetah-v3 o_max=5 algorithm=Lazy-BPQL; skip
  - cells:
      ours: mean_std hc.score algorithm=lazy_bpql; mean_std hc.score algorithm=delayed_sac_ordered
      paper: >-
        value paper.score table=2 environment=HalfCheetah-v3 o_max=5 algorithm=Lazy-BPQL;
        value paper.score table=2 environment=HalfCheetah-v3 o_max=5 algorithm=Delayed-SAC; skip
  - cells:
      ours: >-
        mean_std o520.final_return o_max=5| agent_o_max=5|
        algorithm=lazy_bpql|bpql_constant|delayed_sac_ordered|sac_delay_free
      paper: >-
        min paper.mean_return table=1 environment=InvertedPendulum-v2 o_max=5|x "algorithm=Lazy-BPQL|BPQL (constant-delay)|Delayed-SAC|Delay-free SAC";
        max paper.mean_return table=1 environment=InvertedPendulum-v2 o_max=5|x "algorithm=Lazy-BPQL|BPQL (constant-delay)|Delayed-SAC|Delay-free SAC"
  - cells:
      ours: >-
        mean_std o520.final_return algorithm=lazy_bpql o_max=20 agent_o_max=20;
        mean_std o520.final_return algorithm=delayed_sac_ordered o_max=20
      paper: value paper.mean_return table=1 environment=InvertedPendulum-v2 o_max=20 algorithm=Lazy-BPQL; value paper.mean_return table=1 environment=InvertedPendulum-v2 o_max=20 algorithm=Delayed-SAC
  - cells:
      ours: >-
        mean_std t8.final_return o_max=10;
        mean_std o10.final_return algorithm=delayed_sac_ordered;
        mean_std o10.final_return algorithm=delayed_sac_unordered
      paper: >-
        value paper.mean_return table=8 o_max=10 "algorithm=Unordered agent (delayed-SAC)";
        value paper.mean_return table=8 o_max=10 "algorithm=Ordered agent (delayed-SAC)"
  - cells:
      ours: mean_std o10.final_return algorithm=dcac_newest; mean_std o10.final_return algorithm=dcac_ordered
      paper: value_pm paper.mean_return paper.std_return table=1 environment=InvertedPendulum-v2 o_max=10 algorithm=DC/AC
  - cells:
      ours: >-
        value hc1m.eval_return_mean frames=600000; skip;
        value paper.mean_return table=1 environment=HalfCheetah-v3 o_max=5 algorithm=Lazy-BPQL;
        min hc1m.frames eval_return_mean>5583.9 x0.001;
        mean hc1m.eval_return_mean frames>=200000; skip; skip;
        skip; value hc1m.eval_return_mean frames=210000; skip; value hc1m.eval_return_mean frames=480000
      paper: value_pm paper.mean_return paper.std_return table=1 environment=HalfCheetah-v3 o_max=5 algorithm=Lazy-BPQL; skip
