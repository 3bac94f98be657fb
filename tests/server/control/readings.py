"""A hand-made `ChannelReading` for the controller tests: one side's face temperature and flux,
the rest at rest (plate 25 C, no current), in contact unless told otherwise."""

from __future__ import annotations

from drivers.base import ChannelReading, Side


def reading(side: Side, temp_c: float, flux_w: float, contact: bool = True) -> ChannelReading:
    return ChannelReading(
        side=side,
        board_time_s=0.0,
        face_temp_c=temp_c,
        plate_temp_c=25.0,
        flux_w=flux_w,
        current_a=0.0,
        voltage_v=0.0,
        contact=contact,
    )
