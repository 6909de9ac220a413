# @package env
name: Walker2d-v5                 # the paper used -v3: same 17-dim state, 6-dim action
kwargs:
  xml_file: walker2d.xml          # v2-v4's model (right foot friction 0.9, left 1.9), shipped with gymnasium; v5's walker2d_v5.xml sets both to 1.9
