# @package env
name: Ant-v5                      # the paper used -v3 under mujoco-py >= 2, whose contact forces (cfrc_ext) were all zeros
kwargs:
  include_cfrc_ext_in_observation: false   # v3's 84 contact-force entries were zeros: without them, the paper's 27-dim state (v5 default: 105)
  contact_cost_weight: 0.0        # v5 always charges contact forces; v3's were zeros, so its contact cost was 0
