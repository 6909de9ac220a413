# @package env
name: Ant-v5                      # the paper used -v3 with a 27-dim state
kwargs:
  include_cfrc_ext_in_observation: false   # v5 adds contact forces by default (105 dims); off gives the paper's 27
