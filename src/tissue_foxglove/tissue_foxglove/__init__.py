"""tissue_foxglove: the graph live in Foxglove (a Foxglove WebSocket bridge on the Foxglove SDK)."""

import tissue_contract  # noqa: F401  first: it pins the numerical kernels before numpy loads
