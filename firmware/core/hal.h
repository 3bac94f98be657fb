/* The hardware abstraction a target implements (firmware/host/ for a pty and a plant model,
 * firmware/stm32/ for an STM32F405). Everything the portable core needs, nothing more.
 * All calls are non-blocking. Physical values are SI (degC, W, A, V). */
#ifndef TT_HAL_H
#define TT_HAL_H
#include <stddef.h>
#include <stdint.h>

#include "board.h"

void hal_init(tt_identity *id);          /* clocks, pins, peripherals; fills the board's identity */
uint32_t hal_micros(void);               /* free-running microsecond clock, wraps at 2^32 */
uint32_t hal_millis(void);
size_t hal_uart_read(uint8_t *buf, size_t cap);       /* what has arrived, 0 if nothing */
size_t hal_uart_write(const uint8_t *buf, size_t n);  /* bytes accepted now (0 if TX is full) */
/* One sample of channel ch: thermocouples (face, plate), flux sensor, drive current and voltage,
 * contact switch; fault bits for what the hardware detects (SENSOR for an open thermocouple,
 * SUPPLY for the bridge supply out of range). */
void hal_adc_sample(uint8_t ch, tt_sample *out);
float hal_supply_v(void);                /* the H-bridge supply, V (to turn volts into duty) */
void hal_pwm_set(uint8_t ch, float duty); /* H-bridge duty in [-1, 1]; 0 = both low-side on */
void hal_idle(void);                     /* nothing to do until the next event (sleep, yield) */
#endif
