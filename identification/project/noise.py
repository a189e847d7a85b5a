"""The noise of every measurement entry: stated, tested, or estimated.

Each ``[[measurements]]`` entry has one noise per unit of its residual (a ``pose`` one in mm for
its position and one in deg for its rotation; an ``edge`` one on its joint readings). A stated
one is tested against the residuals; an unstated one (``"estimate"``, or no key) is estimated
from them as a variance component (:mod:`identification.fit.variance_components`). The fit
weighs every residual by the noise *in use*: the stated one when the test accepts it, else the
estimate (unless the caller asks for strictness).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from identification.project.measurement_files import MeasurementData

__all__ = ["NoiseComponent", "NoiseEstimate", "noise_components"]


@dataclass(frozen=True)
class NoiseComponent:
    """One noise of one measurement entry.

    Attributes:
        entry: Index of the entry (its data file) in the problem.
        name: The entry's name.
        unit: ``"mm"`` or ``"deg"``.
        columns: The residual components (columns of the entry's rows) this noise applies to.
        stated: The stated std in ``unit`` (per coordinate, per angle, or per joint reading for
            kinds whose noise is on the joints), or None: estimated.
        on_joints: Whether it is the noise of the joint readings (an ``edge``).
    """

    entry: int
    name: str
    unit: str
    columns: tuple[int, ...]
    stated: float | None
    on_joints: bool = False

    @property
    def key(self) -> tuple[str, str]:
        """``(entry name, unit)``: how noise scales are looked up."""
        return (self.name, self.unit)

    @property
    def per(self) -> str:
        """What one std is the std of, in words."""
        if self.on_joints:
            return "per joint reading"
        if self.unit == "deg":
            return "per angle"
        return "per coordinate" if len(self.columns) > 1 else "per reading"


def noise_components(data: Sequence[MeasurementData], joint_units: Sequence[str]) -> tuple[NoiseComponent, ...]:
    """The noises of every entry, in entry order then mm before deg."""
    out = []
    for index, d in enumerate(data):
        m = d.measurement
        stated = {"mm": m.noise_mm, "deg": m.noise_deg}
        if m.noise_on_joints:
            units = [u for u in ("deg", "mm") if u in joint_units]
            unit = next((u for u in units if stated[u] is not None), units[0] if units else "deg")
            out.append(NoiseComponent(index, m.name, unit, tuple(range(m.rows)), stated[unit], on_joints=True))
            continue
        for unit in ("mm", "deg"):
            columns = tuple(c for c, u in enumerate(m.units) if u == unit)
            if columns:
                out.append(NoiseComponent(index, m.name, unit, columns, stated[unit]))
    return tuple(out)


@dataclass(frozen=True)
class NoiseEstimate:
    """What the residuals say about one noise, and the noise the fit used.

    Attributes:
        component: The noise.
        estimated: The std the residuals say, in the component's unit.
        used: The std the fit weighed by and every std, bound and outlier test uses.
        dof: Degrees of freedom of the estimate (rows less the parameters they spend).
        rows: Residual components it applies to.
        rejected: A stated noise the residuals reject (chi-square, 1 % on both tails).
        p_above: Upper tail of the stated noise's test (NaN when not stated).
        p_below: Lower tail of the stated noise's test (NaN when not stated).
    """

    component: NoiseComponent
    estimated: float
    used: float
    dof: float
    rows: int
    rejected: bool = False
    p_above: float = float("nan")
    p_below: float = float("nan")

    @property
    def source(self) -> str:
        """``"stated"``, ``"estimated"`` or ``"estimate (stated rejected)"``: where ``used`` came from."""
        if self.component.stated is None:
            return "estimated"
        return "estimate (stated rejected)" if self.rejected else "stated"

    def message(self) -> str:
        """The rejection in words, with the estimate beside the stated noise."""
        c = self.component
        return (
            f"{c.name}: the residuals say {self.estimated:#.3g} {c.unit} {c.per}, stated {c.stated:#.3g} {c.unit}"
        )

    def to_json(self) -> dict:
        """``stated_<unit>``, ``estimated_<unit>``, ``used_<unit>``, ``dof_<unit>``."""
        u = self.component.unit
        return {f"stated_{u}": self.component.stated, f"estimated_{u}": self.estimated, f"used_{u}": self.used,
                f"dof_{u}": self.dof}
