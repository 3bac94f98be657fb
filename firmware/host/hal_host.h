#ifndef TT_HAL_HOST_H
#define TT_HAL_HOST_H
#include <stdint.h>

#include "../core/proto.h"

typedef struct {
    char board_id[17];
    uint8_t n_channels;
    uint8_t sides[MAX_CHANNELS];
} host_options;

void hal_host_configure(const host_options *o);
#endif
