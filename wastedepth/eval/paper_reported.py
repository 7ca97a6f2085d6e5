"""The numbers the paper reports, in one table: everything that quotes the paper reads them here.

The paper (``../shared/reference/paper.md``) gives each result as "error ± deviation" in metres;
the project reads the first as the median |error| and the second as its standard deviation
(its Table 3 calls the first "median error"). Experiment 1 has figures only, no numbers.

>>> PAPER["table3"].text()
'0.0298 ± 0.0544 m'
>>> PAPER["exp3_nano"].text()
'no error computed'
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Reported:
    """One result of the paper: where it is, what it measured, and its median ± std (metres).

    ``median_m`` is None where the paper computed no error (it says why in ``what``).
    """

    where: str
    what: str
    median_m: float | None
    std_m: float | None

    def text(self, digits: int = 4) -> str:
        """``"0.0298 ± 0.0544 m"``, the paper's notation (``"no error computed"`` without one)."""
        if self.median_m is None or self.std_m is None:
            return "no error computed"
        return f"{self.median_m:.{digits}f} ± {self.std_m:.{digits}f} m"


PAPER: dict[str, Reported] = {
    "exp2_mask": Reported(
        "section 3.3 (Experiment 2, 6 objects)", "Yolact mask, average", 0.0218, 0.0079
    ),
    "exp2_box": Reported(
        "section 3.3 (Experiment 2, 6 objects)",
        "YOLOv5-small box shrunk by 40 %, average",
        0.0219,
        0.0078,
    ),
    "exp3_small": Reported(
        "section 3.4 (Experiment 3, 9 objects)",
        "YOLOv5-small box shrunk by 40 %, average",
        0.0839,
        0.0771,
    ),
    "exp3_nano": Reported(
        "section 3.4 (Experiment 3, 9 objects)",
        "YOLOv5-nano: only two detections, no error computed",
        None,
        None,
    ),
    "table3": Reported(
        "Table 3 (all experiments, 0.3-6.0 m)",
        "average of the 40 %-shrunk box, camera-LiDAR fusion",
        0.0298,
        0.0544,
    ),
}
