/* The board protocol's constants (docs/protocol.md sections 3-4): types, sizes, bits, reasons. */
#ifndef TT_PROTO_H
#define TT_PROTO_H

enum {
    MSG_HELLO = 0x01, MSG_COMMAND = 0x10, MSG_HEARTBEAT = 0x11, MSG_CONFIG = 0x12,
    MSG_TELEMETRY = 0x80, MSG_IDENTITY = 0x81, MSG_FAULT_REPORT = 0x83, MSG_NACK = 0x84,
    MSG_HEARTBEAT_ACK = 0x91, MSG_CONFIG_ACK = 0x92,
};
enum { MODE_OFF = 0, MODE_CURRENT = 1, MODE_VOLTAGE = 2, MODE_PWM = 3 };
enum {
    FAULT_WATCHDOG = 1u << 0, FAULT_OVERTEMP = 1u << 1, FAULT_OVERCURRENT = 1u << 2,
    FAULT_SENSOR = 1u << 3, FAULT_SUPPLY = 1u << 4, FAULT_DRIVE_DISABLED = 1u << 5,
    FAULT_CONFIG = 1u << 6,
};
enum { NACK_UNKNOWN_TYPE = 1, NACK_BAD_LENGTH = 2, NACK_BAD_VALUE = 3, NACK_VERSION = 4,
       NACK_CHANNEL_COUNT = 5 };
enum { SIDE_MASTER = 0, SIDE_SLAVE = 1 };

#define PROTOCOL_VERSION 1
#define MAX_CHANNELS 2
#define BOARD_CHANNEL 0xFF
#define HEADER_SIZE 3           /* type u8, seq u16 */
#define CRC_SIZE 4
#define MAX_PAYLOAD 250         /* before COBS */
#define MAX_CHUNK 256           /* a longer chunk without delimiter is discarded (clause 2.5) */
#define TELEMETRY_CHANNEL_SIZE 23
#define IDENTITY_HEAD_SIZE 40
#define CHANNEL_INFO_SIZE 17
#define MIN_RATE_HZ 1
#define MAX_RATE_HZ 2000
#define MIN_WATCHDOG_MS 10
#define MAX_WATCHDOG_MS 1000
#endif
