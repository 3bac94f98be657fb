"""Hypothesis strategies for every protocol message (values a float32 can carry exactly)."""

from __future__ import annotations

from hypothesis import strategies as st

from drivers.base import DriveMode, Side
from drivers.protocol.messages import (
    ALL_SENSORS,
    BOARD_CHANNEL,
    ChannelInfo,
    Command,
    Config,
    ConfigAck,
    FaultReport,
    Heartbeat,
    HeartbeatAck,
    Hello,
    Identity,
    Message,
    Nack,
    NackReason,
    Setpoint,
    Telemetry,
    TelemetryChannel,
)

u8 = st.integers(0, 0xFF)
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFFFFFF)
f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
f32_any = st.floats(width=32, allow_nan=False)  # telemetry may carry +-inf from a broken sensor
text16 = st.text(alphabet=st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=16)
n_channels = st.integers(1, 2)

setpoints = st.builds(Setpoint, st.sampled_from(list(DriveMode)), f32)
telemetry_channels = st.builds(
    TelemetryChannel, f32_any, f32_any, f32_any, f32_any, f32_any, u16, st.booleans()
)


@st.composite
def channel_infos(draw: st.DrawFn) -> tuple[ChannelInfo, ...]:
    sides = draw(st.sampled_from([(Side.MASTER,), (Side.SLAVE,), (Side.MASTER, Side.SLAVE)]))
    return tuple(ChannelInfo(side, draw(f32), draw(f32), draw(f32), draw(f32)) for side in sides)


messages: st.SearchStrategy[Message] = st.one_of(
    st.builds(Hello, u8),
    st.builds(Command, st.lists(setpoints, min_size=1, max_size=2).map(tuple)),
    st.builds(Heartbeat, u32),
    st.builds(Config, u16, u16),
    st.builds(Telemetry, u32, u16, st.lists(telemetry_channels, min_size=1, max_size=2).map(tuple)),
    st.builds(
        Identity,
        u8,
        text16,
        text16,
        st.booleans(),
        st.integers(0, ALL_SENSORS),
        u16,
        u16,
        channel_infos(),
    ),
    st.builds(FaultReport, u32, st.sampled_from([0, 1, BOARD_CHANNEL]), u16, u16, u32),
    st.builds(Nack, u8, u16, st.sampled_from(list(NackReason))),
    st.builds(HeartbeatAck, u32, u32),
    st.builds(ConfigAck, st.booleans(), u16, u16),
)
