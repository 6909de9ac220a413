# @package env
name: Humanoid-v5                 # the paper used -v3 under mujoco-py >= 2 (376-dim state, contact forces all zeros); v5
                                  # drops the constant-zero worldbody/root entries, and with the preset 270 dims remain: v3's non-constant entries
kwargs:
  include_cfrc_ext_in_observation: false   # v3's 84 cfrc_ext entries were zeros (no contact information); v5's are real (348 dims with them)
  contact_cost_weight: 0.0        # v3's contact cost was 0 (zero forces); v5 charges the real forces (default 5e-7)
