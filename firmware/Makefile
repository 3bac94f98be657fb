# The reference firmware: the portable core (core/) natively on a pty (host/) and on an
# STM32F405 (stm32/). `make -C firmware host`, `make -C firmware stm32` (needs
# gcc-arm-none-eabi + libnewlib-arm-none-eabi; prints flash and RAM use), `make -C firmware qemu`.
CORE := core/board.c core/cobs.c core/crc32.c core/app.c
CFLAGS_COMMON := -std=c11 -Wall -Wextra -Wpedantic -Werror -O2
BUILD := build

.PHONY: all host stm32 size clean
all: host stm32

host: $(BUILD)/host/teletherm-fw
$(BUILD)/host/teletherm-fw: $(CORE) host/*.c host/*.h core/*.h
	@mkdir -p $(@D)
	$(CC) $(CFLAGS_COMMON) -o $@ $(CORE) host/hal_host.c host/plant.c host/main_host.c -lm

ARM_CC := arm-none-eabi-gcc
ARM_FLAGS := -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 -Os -ffunction-sections \
  -fdata-sections -nostartfiles -specs=nano.specs -specs=nosys.specs -Wl,--gc-sections \
  -Tstm32/stm32f405.ld -DTT_TX_CAPACITY=512

stm32: $(BUILD)/stm32/teletherm-fw.elf
$(BUILD)/stm32/teletherm-fw.elf: $(CORE) stm32/*.c stm32/*.h stm32/stm32f405.ld core/*.h
	@mkdir -p $(@D)
	$(ARM_CC) $(CFLAGS_COMMON) $(ARM_FLAGS) -o $@ $(CORE) stm32/startup.c stm32/hal_stm32.c \
	  stm32/main_stm32.c -lm -Wl,-Map=$(BUILD)/stm32/teletherm-fw.map
	arm-none-eabi-size $@

size: $(BUILD)/stm32/teletherm-fw.elf
	arm-none-eabi-size -A $< | grep -E '^\.(isr_vector|text|rodata|data|bss|stack)'

clean:
	rm -rf $(BUILD)
