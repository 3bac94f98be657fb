/* The HAL of the native build: the UART is a pseudo-terminal (its path printed on stdout as
 * `board /dev/pts/N`), the clock is CLOCK_MONOTONIC, the ADC reads plant.c and the PWM drives it.
 * Lets the portable core run as a process that `teletherm serve` and `teletherm board-check`
 * talk to exactly as they would to a board on a USB-serial adapter. */
#define _XOPEN_SOURCE 700
#define _DEFAULT_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "../core/hal.h"
#include "hal_host.h"
#include "plant.h"

#define SUPPLY_V 5.0

static int master_fd = -1, slave_fd = -1;
static plant_channel plant[MAX_CHANNELS];
static double duty[MAX_CHANNELS];
static uint64_t plant_us;
static host_options opts;

static uint64_t now_us64(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
}

void hal_host_configure(const host_options *o) { opts = *o; }

static void open_pty(void) {
    master_fd = posix_openpt(O_RDWR | O_NOCTTY);
    if (master_fd < 0 || grantpt(master_fd) || unlockpt(master_fd)) {
        perror("teletherm-fw: pty");
        exit(1);
    }
    const char *name = ptsname(master_fd);
    slave_fd = open(name, O_RDWR | O_NOCTTY); /* held open: the link survives host reconnects */
    struct termios t;
    tcgetattr(slave_fd, &t);
    cfmakeraw(&t);
    tcsetattr(slave_fd, TCSANOW, &t);
    fcntl(master_fd, F_SETFL, fcntl(master_fd, F_GETFL) | O_NONBLOCK);
    printf("board %s\n", name);
    fflush(stdout);
}

void hal_init(tt_identity *id) {
    memset(id, 0, sizeof *id);
    size_t n = strlen(opts.board_id);
    memcpy(id->board_id, opts.board_id, n < sizeof id->board_id ? n : sizeof id->board_id);
    memcpy(id->firmware, "teletherm-fw 1", 14); /* NUL-padded by the memset */
    id->simulated = 1;
    id->sensors = 0x3F;
    id->rate_hz = 1000;
    id->watchdog_ms = 100;
    id->n_channels = opts.n_channels;
    for (uint8_t i = 0; i < opts.n_channels; i++) {
        id->channel[i] = (tt_channel_info){opts.sides[i], 2.8f, 3.7f, 5.0f, 45.0f};
        plant_init(&plant[i]);
    }
    plant_us = now_us64();
    open_pty();
}

uint32_t hal_micros(void) { return (uint32_t)now_us64(); }
uint32_t hal_millis(void) { return (uint32_t)(now_us64() / 1000u); }

size_t hal_uart_read(uint8_t *buf, size_t cap) {
    ssize_t n = read(master_fd, buf, cap);
    return n > 0 ? (size_t)n : 0;
}

size_t hal_uart_write(const uint8_t *buf, size_t n) {
    ssize_t k = write(master_fd, buf, n);
    return k > 0 ? (size_t)k : 0;
}

static void advance(void) {
    uint64_t now = now_us64();
    double dt = (double)(now - plant_us) * 1e-6;
    plant_us = now;
    for (uint8_t i = 0; i < opts.n_channels; i++) plant_step(&plant[i], duty[i], SUPPLY_V, dt);
}

void hal_adc_sample(uint8_t ch, tt_sample *out) {
    if (ch == 0) advance();
    const plant_channel *p = &plant[ch];
    out->face_temp_c = (float)(p->face_k - 273.15);
    out->plate_temp_c = (float)(p->sink_k - 273.15);
    out->flux_w = (float)p->flux_w;
    out->current_a = (float)p->current_a;
    out->voltage_v = (float)p->voltage_v;
    out->faults = 0;
    out->contact = true;
}

float hal_supply_v(void) { return (float)SUPPLY_V; }

void hal_pwm_set(uint8_t ch, float d) { duty[ch] = d; }

void hal_idle(void) {
    struct pollfd pfd = {master_fd, POLLIN, 0};
    poll(&pfd, 1, 0);
    struct timespec ts = {0, 100000}; /* 0.1 ms: the schedule's resolution here */
    if (!(pfd.revents & POLLIN)) nanosleep(&ts, NULL);
}
