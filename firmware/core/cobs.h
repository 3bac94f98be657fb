/* Consistent Overhead Byte Stuffing (Cheshire & Baker, IEEE/ACM Trans. Networking 7(2), 1999):
 * frames that contain no zero byte, so 0x00 delimits them (docs/protocol.md clause 2.1). */
#ifndef TT_COBS_H
#define TT_COBS_H
#include <stddef.h>
#include <stdint.h>

/* Encode n bytes (n <= 254 here) into out (n + 1 bytes, no zero); returns the length. */
size_t cobs_encode(const uint8_t *in, size_t n, uint8_t *out);
/* Decode n bytes (no delimiter) into out (capacity cap); returns the length or -1 if malformed. */
int cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap);
#endif
