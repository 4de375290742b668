"""What the Estimator seam asks of an estimator that has no smoother and no innovations (a filter, the GNSS
alone): nothing to drain, nothing to flush, no optional capability, no integrity monitor."""
from __future__ import annotations

from navfuse.types import GnssState


class WithoutSmoother:
    capabilities = frozenset()
    gnss_state = GnssState.TRUSTED  # no integrity monitor: every fix is taken
    noise_fit = None  # its noise is the configured one, not fitted to the log

    def drain_smoothed(self) -> list:
        return []

    def drain_innovations(self) -> list:
        return []

    def finish(self) -> None:
        pass
