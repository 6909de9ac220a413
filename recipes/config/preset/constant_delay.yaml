# @package _global_
# BPQL under a constant delay (the paper's "BPQL (constant-delay)" rows): every state arrives
# exactly delay.o_max steps late; the lazy agent then waits no longer than the delay itself.
delay:
  kind: constant                  # the delay of every state is delay.o_max
