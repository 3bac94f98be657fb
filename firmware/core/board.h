/* The board's side of the link: the C twin of drivers/protocol/board_firmware.py.
 *
 * Sans-I/O, like the Python one: the caller passes the time (now_us, the board's free-running
 * microsecond clock, u32, wrapping) and moves the bytes; no dynamic memory, no globals, no HAL
 * calls in here. One `tt_board` holds everything: the receive buffer (one chunk of at most 256
 * bytes), the transmit ring (whole frames only: telemetry that does not fit is skipped, its seq
 * number used up, as docs/protocol.md clause 5.3 requires), the watchdog, the configuration,
 * the telemetry schedule, the setpoints in force and each channel's fault bits.
 *
 *   tt_board_init(&b, &identity);
 *   tt_board_receive(&b, bytes, n, now_us);       Hello, Command, Heartbeat, Config
 *   tt_board_tick(&b, now_us);                    the watchdog
 *   if (tt_board_telemetry_slot(&b, now_us)) tt_board_send_telemetry(&b, samples);
 *   n = tt_board_peek_tx(&b, &p); k = uart_write(p, n); tt_board_consume_tx(&b, k);
 *   if (tt_board_pop_drive(&b, setpoints)) apply them;
 */
#ifndef TT_BOARD_H
#define TT_BOARD_H
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "proto.h"

#ifndef TT_TX_CAPACITY
#define TT_TX_CAPACITY 512 /* bytes: 8 two-channel telemetry frames */
#endif

typedef struct {
    uint8_t side; /* SIDE_MASTER or SIDE_SLAVE */
    float max_current_a, max_voltage_v, min_temp_c, max_temp_c;
} tt_channel_info;

typedef struct {
    char board_id[16];  /* printable ASCII, NUL-padded: unique per board (e.g. the MCU's UID) */
    char firmware[16];
    uint8_t simulated;  /* Identity flags bit 0 */
    uint8_t sensors;    /* Identity sensor bits */
    uint16_t rate_hz;   /* defaults, until a Config */
    uint16_t watchdog_ms;
    uint8_t n_channels; /* 1 or 2 */
    tt_channel_info channel[MAX_CHANNELS];
} tt_identity;

typedef struct {
    float face_temp_c, plate_temp_c, flux_w, current_a, voltage_v;
    uint16_t faults; /* the HAL's own bits (SENSOR, SUPPLY, ...); the core adds its own */
    bool contact;
} tt_sample;

typedef struct {
    uint8_t mode; /* MODE_* */
    float value;  /* A, V or duty cycle in [-1, 1], already clipped to the limits */
} tt_setpoint;

typedef struct {
    uint32_t frames_rx, bad_chunks, commands_rx, nacks, watchdog_trips;
    uint32_t telemetry_tx, telemetry_skipped, control_dropped;
} tt_stats;

typedef struct {
    tt_identity id;
    uint16_t rate_hz, watchdog_ms;
    /* receive */
    uint8_t rx[MAX_CHUNK];
    uint16_t rx_len;
    bool rx_overlong;
    /* transmit ring, whole frames */
    uint8_t tx[TT_TX_CAPACITY];
    uint16_t tx_head, tx_len;
    uint16_t tx_seq, cmd_seq;
    /* behaviour */
    bool streaming, armed, tripped, drive_changed;
    uint32_t last_cmd_us, next_due_us, slot_us;
    tt_setpoint drive[MAX_CHANNELS];
    uint16_t faults[MAX_CHANNELS]; /* faults the core latched (OVERTEMP, SENSOR) */
    tt_stats stats;
} tt_board;

void tt_board_init(tt_board *b, const tt_identity *id);
void tt_board_receive(tt_board *b, const uint8_t *data, size_t n, uint32_t now_us);
void tt_board_tick(tt_board *b, uint32_t now_us);
bool tt_board_telemetry_slot(tt_board *b, uint32_t now_us);
void tt_board_send_telemetry(tt_board *b, const tt_sample *samples);
bool tt_board_pop_drive(tt_board *b, tt_setpoint *out);
size_t tt_board_peek_tx(const tt_board *b, const uint8_t **data);
void tt_board_consume_tx(tt_board *b, size_t n);
void tt_board_link_reset(tt_board *b);
#endif
