"""The error bases of the toolkit's command families: each CLI reports its family's errors in one line.

The runtime's own errors (`runtime.manifest.BundleError`, ValueError for bad frames) stay in the runtime,
which a bundle carries without this package; the commands turn them into their family's error where they
open a bundle.
"""


class ExportError(RuntimeError):
    """recsm-export could not build a bundle (bad options or checkpoint, wrong opset, failed validation)."""


class RunError(RuntimeError):
    """recsm-run (one stream or many) or recsm-calibrate could not run: bad input, a refused bundle or output folder."""
