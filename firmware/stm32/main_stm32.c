/* teletherm-fw on the STM32F405: the portable core's main loop, forever. */
#include "../core/app.h"

static tt_app app; /* in .bss: no heap, nothing on the stack of any size */

int main(void) {
    tt_app_init(&app);
    for (;;) tt_app_step(&app);
}
