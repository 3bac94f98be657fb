/* The firmware's main loop, portable: the board state machine wired to the HAL, and the drive
 * modes turned into an H-bridge duty (a PI current loop for MODE_CURRENT). */
#ifndef TT_APP_H
#define TT_APP_H
#include "board.h"

typedef struct {
    tt_board board;
    tt_setpoint drive[MAX_CHANNELS];
    float integral[MAX_CHANNELS]; /* current loop state, V */
    float last_current_a[MAX_CHANNELS];
    uint32_t last_us;
} tt_app;

void tt_app_init(tt_app *app);
void tt_app_step(tt_app *app); /* one pass: receive, watchdog, drive, telemetry, transmit */
#endif
