/* See board.h. Mirrors drivers/protocol/board_firmware.py function by function. */
#include "board.h"

#include <math.h>
#include <string.h>

#include "cobs.h"
#include "crc32.h"
#include "wire.h"

#define BITS_TRIP (FAULT_WATCHDOG | FAULT_DRIVE_DISABLED)

static int32_t since(uint32_t now, uint32_t then) { return (int32_t)(now - then); }

void tt_board_init(tt_board *b, const tt_identity *id) {
    memset(b, 0, sizeof *b);
    b->id = *id;
    b->rate_hz = id->rate_hz;
    b->watchdog_ms = id->watchdog_ms;
}

void tt_board_link_reset(tt_board *b) {
    b->rx_len = 0;
    b->rx_overlong = false;
    b->streaming = false;
}

/* -- transmit ------------------------------------------------------------------------------ */
static size_t tx_free(const tt_board *b) { return TT_TX_CAPACITY - b->tx_len; }

static void tx_put(tt_board *b, const uint8_t *data, size_t n) {
    for (size_t i = 0; i < n; i++) {
        b->tx[(b->tx_head + b->tx_len) % TT_TX_CAPACITY] = data[i];
        b->tx_len++;
    }
}

size_t tt_board_peek_tx(const tt_board *b, const uint8_t **data) {
    *data = &b->tx[b->tx_head];
    size_t contiguous = TT_TX_CAPACITY - b->tx_head;
    return b->tx_len < contiguous ? b->tx_len : contiguous;
}

void tt_board_consume_tx(tt_board *b, size_t n) {
    if (n > b->tx_len) n = b->tx_len;
    b->tx_head = (uint16_t)((b->tx_head + n) % TT_TX_CAPACITY);
    b->tx_len = (uint16_t)(b->tx_len - n);
}

/* Encode one frame; every frame uses up one seq number, sent or not (clause 2.2). Returns
 * whether it was queued (whole, or not at all). */
static bool send(tt_board *b, uint8_t type, const uint8_t *body, size_t n) {
    uint8_t payload[MAX_PAYLOAD];
    uint8_t wire[MAX_PAYLOAD + 2];
    payload[0] = type;
    put_u16(&payload[1], b->tx_seq);
    b->tx_seq++;
    memcpy(&payload[HEADER_SIZE], body, n);
    size_t len = HEADER_SIZE + n;
    put_u32(&payload[len], crc32_iso_hdlc(payload, len));
    len += CRC_SIZE;
    size_t w = cobs_encode(payload, len, wire);
    wire[w++] = 0x00;
    if (w > tx_free(b)) return false;
    tx_put(b, wire, w);
    return true;
}

static void send_control(tt_board *b, uint8_t type, const uint8_t *body, size_t n) {
    if (!send(b, type, body, n)) b->stats.control_dropped++;
}

static void nack(tt_board *b, uint8_t type, uint16_t seq, uint8_t reason) {
    uint8_t body[4] = {type, 0, 0, reason};
    put_u16(&body[1], seq);
    b->stats.nacks++;
    send_control(b, MSG_NACK, body, sizeof body);
}

static void fault_report(tt_board *b, uint32_t now_us, uint8_t ch, uint16_t raised,
                         uint16_t active, uint32_t detail) {
    uint8_t body[13];
    put_u32(&body[0], now_us);
    body[4] = ch;
    put_u16(&body[5], raised);
    put_u16(&body[7], active);
    put_u32(&body[9], detail);
    send_control(b, MSG_FAULT_REPORT, body, sizeof body);
}

/* -- messages --------------------------------------------------------------------------------- */
static void send_identity(tt_board *b) {
    uint8_t body[IDENTITY_HEAD_SIZE + MAX_CHANNELS * CHANNEL_INFO_SIZE];
    const tt_identity *id = &b->id;
    body[0] = PROTOCOL_VERSION;
    memcpy(&body[1], id->board_id, 16);
    memcpy(&body[17], id->firmware, 16);
    body[33] = id->simulated & 1;
    body[34] = id->sensors & 0x3F;
    put_u16(&body[35], b->rate_hz);
    put_u16(&body[37], b->watchdog_ms);
    body[39] = id->n_channels;
    uint8_t *p = &body[IDENTITY_HEAD_SIZE];
    for (uint8_t i = 0; i < id->n_channels; i++, p += CHANNEL_INFO_SIZE) {
        const tt_channel_info *c = &id->channel[i];
        p[0] = c->side;
        put_f32(&p[1], c->max_current_a);
        put_f32(&p[5], c->max_voltage_v);
        put_f32(&p[9], c->min_temp_c);
        put_f32(&p[13], c->max_temp_c);
    }
    send_control(b, MSG_IDENTITY, body, IDENTITY_HEAD_SIZE + id->n_channels * CHANNEL_INFO_SIZE);
}

/* The host spoke: stream from now on (the schedule starts at this instant). */
static void start_streaming(tt_board *b, uint32_t now) {
    if (!b->streaming) b->next_due_us = now;
    b->streaming = true;
}

static float clip(float v, float bound) { return v > bound ? bound : (v < -bound ? -bound : v); }

static void on_command(tt_board *b, uint16_t seq, const uint8_t *body, size_t n, uint32_t now) {
    if (n % 5 != 0 || n == 0 || n / 5 > MAX_CHANNELS) return; /* bad length: a bad frame */
    size_t count = n / 5;
    tt_setpoint sp[MAX_CHANNELS];
    for (size_t i = 0; i < count; i++) {
        sp[i].mode = body[5 * i];
        sp[i].value = get_f32(&body[5 * i + 1]);
        if (sp[i].mode > MODE_PWM || !isfinite(sp[i].value)) return; /* a bad frame: dropped */
    }
    if (count != b->id.n_channels) {
        nack(b, MSG_COMMAND, seq, NACK_CHANNEL_COUNT);
        return;
    }
    b->stats.commands_rx++;
    start_streaming(b, now);
    b->armed = true;
    b->tripped = false;
    b->last_cmd_us = now;
    b->cmd_seq = seq;
    for (size_t i = 0; i < count; i++) {
        const tt_channel_info *c = &b->id.channel[i];
        float bound = sp[i].mode == MODE_CURRENT   ? c->max_current_a
                      : sp[i].mode == MODE_VOLTAGE ? c->max_voltage_v
                      : sp[i].mode == MODE_PWM     ? 1.0f
                                                   : 0.0f;
        b->drive[i].mode = sp[i].mode;
        b->drive[i].value = clip(sp[i].value, bound);
    }
    b->drive_changed = true;
}

static void on_config(tt_board *b, const uint8_t *body) {
    uint16_t rate = get_u16(&body[0]), wd = get_u16(&body[2]);
    bool ok = rate >= MIN_RATE_HZ && rate <= MAX_RATE_HZ && wd >= MIN_WATCHDOG_MS &&
              wd <= MAX_WATCHDOG_MS;
    if (ok) {
        b->rate_hz = rate;
        b->watchdog_ms = wd;
    }
    uint8_t ack[5] = {ok ? 1 : 0};
    put_u16(&ack[1], b->rate_hz);
    put_u16(&ack[3], b->watchdog_ms);
    send_control(b, MSG_CONFIG_ACK, ack, sizeof ack);
}

static bool is_board_to_host(uint8_t type) {
    return type == MSG_TELEMETRY || type == MSG_IDENTITY || type == MSG_FAULT_REPORT ||
           type == MSG_NACK || type == MSG_HEARTBEAT_ACK || type == MSG_CONFIG_ACK;
}

/* Body lengths of the board-to-host types, so a frame that would not decode is dropped, not
 * Nacked (the host's codec drops it too: clause 2.4). */
static bool board_to_host_length_ok(uint8_t type, size_t n) {
    switch (type) {
    case MSG_TELEMETRY: return n == 6 + 23 || n == 6 + 46;
    case MSG_IDENTITY: return n == 57 || n == 74;
    case MSG_FAULT_REPORT: return n == 13;
    case MSG_NACK: return n == 4;
    case MSG_HEARTBEAT_ACK: return n == 8;
    case MSG_CONFIG_ACK: return n == 5;
    default: return false;
    }
}

static void handle(tt_board *b, const uint8_t *p, size_t n, uint32_t now) {
    uint8_t type = p[0];
    uint16_t seq = get_u16(&p[1]);
    const uint8_t *body = &p[HEADER_SIZE];
    size_t len = n - HEADER_SIZE - CRC_SIZE;
    switch (type) {
    case MSG_HELLO:
        if (len != 1) goto bad;
        start_streaming(b, now);
        send_identity(b);
        break;
    case MSG_COMMAND:
        on_command(b, seq, body, len, now);
        break;
    case MSG_HEARTBEAT: {
        if (len != 4) goto bad;
        uint8_t ack[8];
        memcpy(ack, body, 4);
        put_u32(&ack[4], now);
        start_streaming(b, now);
        send_control(b, MSG_HEARTBEAT_ACK, ack, sizeof ack);
        break;
    }
    case MSG_CONFIG:
        if (len != 4) goto bad;
        on_config(b, body);
        break;
    default:
        if (is_board_to_host(type) && board_to_host_length_ok(type, len)) {
            nack(b, type, seq, NACK_UNKNOWN_TYPE);
            break;
        }
        goto bad;
    }
    b->stats.frames_rx++;
    return;
bad:
    b->stats.bad_chunks++;
}

static void on_chunk(tt_board *b, uint32_t now) {
    uint8_t payload[MAX_CHUNK];
    int n = cobs_decode(b->rx, b->rx_len, payload, sizeof payload);
    if (n < HEADER_SIZE + CRC_SIZE) {
        b->stats.bad_chunks++;
        return;
    }
    size_t end = (size_t)n - CRC_SIZE;
    if (crc32_iso_hdlc(payload, end) != get_u32(&payload[end])) { /* never acted upon */
        b->stats.bad_chunks++;
        return;
    }
    handle(b, payload, (size_t)n, now);
}

void tt_board_receive(tt_board *b, const uint8_t *data, size_t n, uint32_t now_us) {
    for (size_t i = 0; i < n; i++) {
        uint8_t c = data[i];
        if (c == 0) {
            if (b->rx_overlong) b->stats.bad_chunks++;
            else if (b->rx_len > 0) on_chunk(b, now_us); /* empty chunks: idle fill */
            b->rx_len = 0;
            b->rx_overlong = false;
        } else if (!b->rx_overlong) {
            if (b->rx_len == MAX_CHUNK) b->rx_overlong = true; /* discard up to the next 0x00 */
            else b->rx[b->rx_len++] = c;
        }
    }
}

/* -- the watchdog and the telemetry schedule ------------------------------------------------ */
void tt_board_tick(tt_board *b, uint32_t now_us) {
    if (!b->armed || b->tripped) return;
    int32_t quiet = since(now_us, b->last_cmd_us);
    if (quiet <= (int32_t)b->watchdog_ms * 1000) return;
    b->tripped = true;
    b->stats.watchdog_trips++;
    for (uint8_t i = 0; i < b->id.n_channels; i++) b->drive[i] = (tt_setpoint){MODE_OFF, 0.0f};
    b->drive_changed = true;
    fault_report(b, now_us, BOARD_CHANNEL, BITS_TRIP, BITS_TRIP, (uint32_t)(quiet + 500) / 1000u);
}

bool tt_board_telemetry_slot(tt_board *b, uint32_t now_us) {
    if (!b->streaming || since(now_us, b->next_due_us) < 0) return false;
    uint32_t period = 1000000u / b->rate_hz;
    uint32_t late = (uint32_t)since(now_us, b->next_due_us);
    b->slot_us = b->next_due_us;
    if (late > 2 * period) b->slot_us += period * (late / period - 1); /* whole periods skipped */
    b->next_due_us = b->slot_us + period;
    return true;
}

static uint16_t own_faults(tt_board *b, uint8_t i, const tt_sample *s, uint32_t now) {
    const tt_channel_info *c = &b->id.channel[i];
    uint16_t bits = 0;
    if (!isfinite(s->face_temp_c) || !isfinite(s->plate_temp_c)) bits |= FAULT_SENSOR;
    else if (s->face_temp_c > c->max_temp_c || s->face_temp_c < c->min_temp_c) bits |= FAULT_OVERTEMP;
    if (isfinite(s->current_a) && fabsf(s->current_a) > 1.2f * c->max_current_a) bits |= FAULT_OVERCURRENT;
    uint16_t raised = (uint16_t)(bits & ~b->faults[i]);
    b->faults[i] = bits;
    if (raised && b->drive[i].mode != MODE_OFF) { /* off on any own fault (clause 3.2) */
        b->drive[i] = (tt_setpoint){MODE_OFF, 0.0f};
        b->drive_changed = true;
    }
    if (raised) fault_report(b, now, i, (uint16_t)(raised | FAULT_DRIVE_DISABLED),
                             (uint16_t)(bits | FAULT_DRIVE_DISABLED), 0);
    return bits;
}

void tt_board_send_telemetry(tt_board *b, const tt_sample *samples) {
    uint8_t body[6 + MAX_CHANNELS * TELEMETRY_CHANNEL_SIZE];
    put_u32(&body[0], b->slot_us);
    put_u16(&body[4], b->cmd_seq);
    uint8_t *p = &body[6];
    for (uint8_t i = 0; i < b->id.n_channels; i++, p += TELEMETRY_CHANNEL_SIZE) {
        const tt_sample *s = &samples[i];
        uint16_t bits = (uint16_t)((s->faults | own_faults(b, i, s, b->slot_us)) & 0x7F);
        if (b->tripped) bits |= FAULT_WATCHDOG;
        if (b->tripped || b->drive[i].mode == MODE_OFF) bits |= FAULT_DRIVE_DISABLED;
        put_f32(&p[0], s->face_temp_c);
        put_f32(&p[4], s->plate_temp_c);
        put_f32(&p[8], s->flux_w);
        put_f32(&p[12], s->current_a);
        put_f32(&p[16], s->voltage_v);
        put_u16(&p[20], bits);
        p[22] = s->contact ? 1 : 0;
    }
    b->stats.telemetry_tx++;
    if (!send(b, MSG_TELEMETRY, body, 6 + (size_t)b->id.n_channels * TELEMETRY_CHANNEL_SIZE))
        b->stats.telemetry_skipped++; /* no room: skipped, seq used up (clause 5.3) */
}

bool tt_board_pop_drive(tt_board *b, tt_setpoint *out) {
    if (!b->drive_changed) return false;
    b->drive_changed = false;
    memcpy(out, b->drive, sizeof b->drive);
    return true;
}
