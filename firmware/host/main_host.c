/* teletherm-fw (native): the reference firmware's portable core on a pseudo-terminal.
 *   teletherm-fw [--board-id ID] [--sides master,slave|master|slave] [--duration S]
 * Prints `board /dev/pts/N`, then serves the board protocol until SIGTERM/SIGINT. */
#define _POSIX_C_SOURCE 200809L
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../core/app.h"
#include "../core/hal.h"
#include "hal_host.h"

static volatile sig_atomic_t stop;
static void on_signal(int sig) { (void)sig; stop = 1; }

static int parse_sides(const char *s, host_options *o) {
    if (strcmp(s, "master,slave") == 0) { o->n_channels = 2; o->sides[0] = SIDE_MASTER; o->sides[1] = SIDE_SLAVE; }
    else if (strcmp(s, "slave,master") == 0) { o->n_channels = 2; o->sides[0] = SIDE_SLAVE; o->sides[1] = SIDE_MASTER; }
    else if (strcmp(s, "master") == 0) { o->n_channels = 1; o->sides[0] = SIDE_MASTER; }
    else if (strcmp(s, "slave") == 0) { o->n_channels = 1; o->sides[0] = SIDE_SLAVE; }
    else return -1;
    return 0;
}

static tt_app app; /* static: no dynamic memory, and off the stack */

int main(int argc, char **argv) {
    host_options o = {"fw-native", 2, {SIDE_MASTER, SIDE_SLAVE}};
    double duration_s = -1;
    for (int i = 1; i < argc; i++) {
        if (strcmp(argv[i], "--board-id") == 0 && i + 1 < argc) {
            snprintf(o.board_id, sizeof o.board_id, "%s", argv[++i]);
        } else if (strcmp(argv[i], "--sides") == 0 && i + 1 < argc && parse_sides(argv[i + 1], &o) == 0) {
            i++;
        } else if (strcmp(argv[i], "--duration") == 0 && i + 1 < argc) {
            duration_s = atof(argv[++i]);
        } else {
            fprintf(stderr, "usage: %s [--board-id ID] [--sides master,slave|master|slave] [--duration S]\n", argv[0]);
            return 2;
        }
    }
    signal(SIGTERM, on_signal);
    signal(SIGINT, on_signal);
    hal_host_configure(&o);
    tt_app_init(&app);
    uint32_t start_ms = hal_millis();
    while (!stop) {
        tt_app_step(&app);
        if (duration_s >= 0 && (double)(hal_millis() - start_ms) >= duration_s * 1000.0) break;
    }
    return 0;
}
