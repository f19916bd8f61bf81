# README, "Studies": which pairs of input delay and B error does PD+CTR, with Table 2's gains, survive?
# The paper's Table 2 is the row at 100 ms of this grid.
name: PD+CTR, delay x B error (Table 2 gains)
config: table2.yaml
controllers: [pd_ctr]
torque_policy: abort
grid:
  delay: {range: [0.02, 0.2], count: 19}
  b_scale_percent: {range: [-75, 150], count: 19}
chunk_size: 100
