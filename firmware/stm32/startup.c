/* Reset and vectors for the STM32F405 (ARMv7-M): copy .data, zero .bss, enable the FPU, main().
   Only the handlers the firmware uses are named; every other vector parks in a loop that has
   no drive on (the H-bridge inputs are left as the last duty: see fault_handler). */
#include <stdint.h>

#include "regs.h"

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
extern int main(void);
void Reset_Handler(void);
void SysTick_Handler(void);
void USART1_IRQHandler(void);
void hal_stm32_fault(void);

static void fault_handler(void) {
    hal_stm32_fault(); /* bridge off */
    for (;;) {
    }
}

void Reset_Handler(void) {
    uint32_t *src = &_sidata;
    for (uint32_t *dst = &_sdata; dst < &_edata;) *dst++ = *src++;
    for (uint32_t *dst = &_sbss; dst < &_ebss;) *dst++ = 0;
    SCB_CPACR |= 0xFu << 20; /* CP10, CP11: full access to the FPU */
    __asm volatile("dsb\n isb");
    main();
    fault_handler();
}

#define VECTORS (16 + 82)
#define V(f) ((uintptr_t)(f))
__attribute__((section(".isr_vector"), used)) const uintptr_t vectors[VECTORS] = {
    [0] = V(&_estack),
    [1] = V(Reset_Handler),
    [2] = V(fault_handler), /* NMI */
    [3] = V(fault_handler), /* HardFault */
    [4] = V(fault_handler), /* MemManage */
    [5] = V(fault_handler), /* BusFault */
    [6] = V(fault_handler), /* UsageFault */
    [15] = V(SysTick_Handler),
    [16 + USART1_IRQN] = V(USART1_IRQHandler),
};
