/* CRC-32/ISO-HDLC (zlib): poly 0x04C11DB7 reflected, init and xorout 0xFFFFFFFF; check value
 * 0xCBF43926 for "123456789" (docs/protocol.md clause 2.3). Half-byte table: 64 bytes of flash,
 * two lookups per byte (~600 cycles, ~4 us at 168 MHz, for a telemetry frame). */
#ifndef TT_CRC32_H
#define TT_CRC32_H
#include <stddef.h>
#include <stdint.h>

uint32_t crc32_iso_hdlc(const uint8_t *data, size_t n);
#endif
