"""Networks shared by the algorithms: `common` (masks, batch norm, stacked dense layers, the
counter hash), `actor` (MAAC's stacked MLP policy), `attention` (MAAC's attention critic, one
member and the fused K-member ensemble), `mlp` (plain stacked MLPs for the baselines)."""
