# Reference firmware of the valve controller (ATmega328P, 16 MHz) and its host unit tests.
#   make            firmware: build/hopper-valve.hex (avr-gcc, avr-libc)
#   make test       host unit tests (gcc) against the test vectors of ../docs/protocol.md
#   make build/pty_device   the device code on a host pty (prints its path; for the Python tests)
#   make flash PORT=/dev/ttyACM0   upload with avrdude through the Arduino bootloader
MCU ?= atmega328p
F_CPU ?= 16000000UL
BAUD ?= 115200UL
PORT ?= /dev/ttyACM0
AVR_CC ?= avr-gcc
AVR_OBJCOPY ?= avr-objcopy
AVR_SIZE ?= avr-size
CC ?= gcc
WARN = -std=c99 -Wall -Wextra -Werror -Wshadow
SRC = src/protocol.c src/device.c
HDR = src/protocol.h src/device.h

all: build/hopper-valve.hex

build:
	mkdir -p build

build/hopper-valve.elf: src/main_avr.c $(SRC) $(HDR) | build
	$(AVR_CC) -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DBAUD=$(BAUD) -Os $(WARN) -ffunction-sections -fdata-sections \
		-Wl,--gc-sections -o $@ src/main_avr.c $(SRC)
	$(AVR_SIZE) $@

build/hopper-valve.hex: build/hopper-valve.elf
	$(AVR_OBJCOPY) -O ihex -R .eeprom $< $@

build/test_host: test/test_host.c $(SRC) $(HDR) | build
	$(CC) $(WARN) -O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all -o $@ test/test_host.c $(SRC)

# The device code on a host pty, for the Python driver's tests (tests/test_firmware_pty.py).
build/pty_device: test/pty_device.c $(SRC) $(HDR) | build
	$(CC) $(WARN) -O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all -o $@ test/pty_device.c $(SRC)

test: build/test_host
	./build/test_host ../docs/protocol.md

flash: build/hopper-valve.hex
	avrdude -p m328p -c arduino -P $(PORT) -b 115200 -U flash:w:build/hopper-valve.hex:i

clean:
	rm -rf build

.PHONY: all test flash clean
