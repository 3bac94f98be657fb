/* The HAL on an STM32F405 board (e.g. Olimex STM32-H405, Adafruit Feather STM32F405): 168 MHz
 * from an 8 MHz crystal, USART1 (PA9 TX, PA10 RX) at 921,600 baud 8N1 with an RX interrupt into
 * a ring buffer, SysTick for the microsecond clock, ADC1 for the analog front end, TIM3 at 20 kHz
 * for two H-bridges (DRV8871-class, IN1/IN2 per channel: PA6/PA7, PB0/PB1).
 *
 * Analog front end (the reference board of docs/bringup.md; change CAL for yours), 12-bit ADC
 * on 3.3 V: thermocouples through AD8495 amplifiers (5 mV/degC, 1.25 V at 0 degC); flux sensor
 * amplified to 0.1 V/W around 1.65 V; drive current by a 10 mOhm shunt and an INA240A2 (gain
 * 50: 0.5 V/A around 1.65 V); bridge voltage by a 1:4 divider around 1.65 V (differential).
 * Channel 0 (master): PA0 face, PA1 plate, PA2 flux, PA3 current, PA4 voltage; channel 1
 * (slave): PC0-PC4 (ADC IN10-IN14). Contact switches PB12, PB13 (to ground, pulled up). */
#include <math.h>
#include <string.h>

#include "../core/hal.h"
#include "regs.h"

#define SYSCLK_HZ 168000000u
#define PWM_TOP 4199u /* 84 MHz / 20 kHz - 1 */
#define RX_SIZE 256u  /* power of two */

static volatile uint32_t ms_ticks;
static volatile uint8_t rx_ring[RX_SIZE];
static volatile uint32_t rx_head, rx_tail;

typedef struct {
    uint8_t adc_channel[5]; /* face, plate, flux, current, voltage */
} channel_pins;

static const channel_pins PINS[2] = {{{0, 1, 2, 3, 4}}, {{10, 11, 12, 13, 14}}};
/* SI value = (volts - offset) * gain */
static const float CAL_OFFSET_V[5] = {1.25f, 1.25f, 1.65f, 1.65f, 1.65f};
static const float CAL_GAIN[5] = {200.0f, 200.0f, 10.0f, 2.0f, 4.0f};

static void wait_bounded(volatile uint32_t *reg, uint32_t mask) {
    for (uint32_t i = 0; i < 1000000u && !(*reg & mask); i++) {
    }
}

static void clock_init(void) {
    RCC_CR |= 1u << 16; /* HSE on */
    wait_bounded(&RCC_CR, 1u << 17);
    /* PLL: 8 MHz / M=8 * N=336 / P=2 = 168 MHz; Q=7 (48 MHz USB) */
    RCC_PLLCFGR = 8u | (336u << 6) | (0u << 16) | (1u << 22) | (7u << 24);
    RCC_CR |= 1u << 24;
    wait_bounded(&RCC_CR, 1u << 25);
    FLASH_ACR = 5u | (1u << 8) | (1u << 9) | (1u << 10); /* 5 wait states, prefetch, caches */
    RCC_CFGR = (5u << 10) | (4u << 13) | 2u;             /* APB1 /4, APB2 /2, SYSCLK = PLL */
}

static void gpio_af(uint32_t port, uint32_t pin, uint32_t af) {
    GPIO_MODER(port) = (GPIO_MODER(port) & ~(3u << (2 * pin))) | (2u << (2 * pin));
    if (pin < 8) GPIO_AFRL(port) = (GPIO_AFRL(port) & ~(0xFu << (4 * pin))) | (af << (4 * pin));
    else GPIO_AFRH(port) = (GPIO_AFRH(port) & ~(0xFu << (4 * (pin - 8)))) | (af << (4 * (pin - 8)));
}

static void gpio_analog(uint32_t port, uint32_t pin) { GPIO_MODER(port) |= 3u << (2 * pin); }

static void hex_id(char *out) {
    static const char HEX[] = "0123456789abcdef";
    uint32_t w0 = REG(UID_BASE), w1 = REG(UID_BASE + 4), w2 = REG(UID_BASE + 8);
    uint32_t a = w0 ^ w2, b = w1;
    for (int i = 0; i < 8; i++) out[i] = HEX[(a >> (28 - 4 * i)) & 0xF];
    for (int i = 0; i < 8; i++) out[8 + i] = HEX[(b >> (28 - 4 * i)) & 0xF];
}

void hal_init(tt_identity *id) {
    clock_init();
    RCC_AHB1ENR |= 0x7u;                 /* GPIOA, B, C */
    RCC_APB1ENR |= 1u << 1;              /* TIM3 */
    RCC_APB2ENR |= (1u << 4) | (1u << 8); /* USART1, ADC1 */
    /* USART1: PA9/PA10 AF7, 921,600 baud from 84 MHz (USARTDIV 5.6875: +0.16 %) */
    gpio_af(GPIOA, 9, 7);
    gpio_af(GPIOA, 10, 7);
    USART_BRR = (5u << 4) | 11u;
    USART_CR1 = (1u << 13) | (1u << 5) | (1u << 3) | (1u << 2); /* UE, RXNEIE, TE, RE */
    NVIC_ISER(USART1_IRQN / 32) = 1u << (USART1_IRQN % 32);
    /* SysTick: 1 ms from the core clock */
    SYST_RVR = SYSCLK_HZ / 1000u - 1u;
    SYST_CVR = 0;
    SYST_CSR = 7u;
    /* TIM3 PWM at 20 kHz on CH1-CH4 (PA6, PA7, PB0, PB1: AF2) */
    gpio_af(GPIOA, 6, 2);
    gpio_af(GPIOA, 7, 2);
    gpio_af(GPIOB, 0, 2);
    gpio_af(GPIOB, 1, 2);
    TIM_PSC(TIM3) = 0;
    TIM_ARR(TIM3) = PWM_TOP;
    TIM_CCMR1(TIM3) = (6u << 4) | (1u << 3) | (6u << 12) | (1u << 11);
    TIM_CCMR2(TIM3) = (6u << 4) | (1u << 3) | (6u << 12) | (1u << 11);
    TIM_CCER(TIM3) = (1u << 0) | (1u << 4) | (1u << 8) | (1u << 12);
    TIM_EGR(TIM3) = 1u;
    TIM_CR1(TIM3) = (1u << 7) | 1u;
    /* ADC1: analog pins, 84 cycles per sample (~5 us per conversion at 21 MHz) */
    for (uint32_t p = 0; p < 5; p++) {
        gpio_analog(GPIOA, p);
        gpio_analog(GPIOC, p);
    }
    GPIO_PUPDR(GPIOB) |= (1u << 24) | (1u << 26); /* PB12, PB13 pull-ups */
    ADC_SMPR1 = 0x00924924u & 0x7FFFFFFu;
    ADC_SMPR2 = 0x24924924u;
    ADC_SQR1 = 0;
    ADC_CR2 = 1u; /* ADON */

    memset(id, 0, sizeof *id);
    hex_id(id->board_id);
    memcpy(id->firmware, "teletherm-fw 1", 14);
    id->simulated = 0;
    id->sensors = 0x3F;
    id->rate_hz = 1000;
    id->watchdog_ms = 100;
    id->n_channels = 2;
    id->channel[0] = (tt_channel_info){SIDE_MASTER, 2.8f, 3.7f, 5.0f, 45.0f};
    id->channel[1] = (tt_channel_info){SIDE_SLAVE, 2.8f, 3.7f, 5.0f, 45.0f};
}

void SysTick_Handler(void) { ms_ticks++; }

uint32_t hal_millis(void) { return ms_ticks; }

uint32_t hal_micros(void) {
    uint32_t ms, cvr;
    do {
        ms = ms_ticks;
        cvr = SYST_CVR;
    } while (ms != ms_ticks);
    return ms * 1000u + (SYST_RVR - cvr) / (SYSCLK_HZ / 1000000u);
}

void USART1_IRQHandler(void) {
    uint32_t sr = USART_SR;
    if (sr & (USART_SR_RXNE | USART_SR_ORE)) {
        uint8_t c = (uint8_t)USART_DR;
        if (rx_head - rx_tail < RX_SIZE) rx_ring[rx_head++ % RX_SIZE] = c;
    }
}

size_t hal_uart_read(uint8_t *buf, size_t cap) {
    size_t n = 0;
    while (n < cap && rx_tail != rx_head) buf[n++] = rx_ring[rx_tail++ % RX_SIZE];
    return n;
}

size_t hal_uart_write(const uint8_t *buf, size_t n) {
    size_t k = 0; /* polled: one byte per TXE; a DMA channel would free the CPU (~87 us/frame) */
    while (k < n && (USART_SR & USART_SR_TXE)) USART_DR = buf[k++];
    return k;
}

static float adc_volts(uint8_t channel) {
    ADC_SQR3 = channel;
    ADC_CR2 |= 1u << 30; /* SWSTART */
    wait_bounded(&ADC_SR, 1u << 1);
    return (float)(ADC_DR & 0xFFFu) * (3.3f / 4095.0f);
}

void hal_adc_sample(uint8_t ch, tt_sample *out) {
    float v[5];
    for (int k = 0; k < 5; k++) v[k] = (adc_volts(PINS[ch].adc_channel[k]) - CAL_OFFSET_V[k]) * CAL_GAIN[k];
    out->face_temp_c = v[0];
    out->plate_temp_c = v[1];
    out->flux_w = v[2];
    out->current_a = v[3];
    out->voltage_v = v[4];
    out->faults = 0;
    /* an AD8495 with an open thermocouple rails high: report it as a sensor fault, value NaN */
    if (v[0] > 300.0f) { out->face_temp_c = NAN; out->faults |= FAULT_SENSOR; }
    if (v[1] > 300.0f) { out->plate_temp_c = NAN; out->faults |= FAULT_SENSOR; }
    out->contact = !(GPIO_IDR(GPIOB) & (1u << (12 + ch)));
}

float hal_supply_v(void) { return 12.0f; }

void hal_pwm_set(uint8_t ch, float duty) {
    uint32_t a = 1u + 2u * ch, b = 2u + 2u * ch;
    uint32_t level = (uint32_t)(fabsf(duty) * (float)PWM_TOP);
    TIM_CCR(TIM3, a) = duty > 0 ? level : 0u; /* IN1 PWM, IN2 low: forward */
    TIM_CCR(TIM3, b) = duty < 0 ? level : 0u; /* IN2 PWM, IN1 low: reverse */
}

void hal_stm32_fault(void) {
    for (uint32_t n = 1; n <= 4; n++) TIM_CCR(TIM3, n) = 0u;
}

void hal_idle(void) { __asm volatile("wfi"); } /* the next SysTick or UART byte wakes it */
