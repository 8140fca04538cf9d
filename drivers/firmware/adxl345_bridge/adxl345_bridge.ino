// ADXL345 ↔ USB serial bridge for the shakelab bench (Arduino; tested in simulation only).
//
// Wire protocol: drivers/bridge_wire.py (the host driver and the simulated bridge speak the same).
//   Command mode, ASCII lines ending in '\n', one reply line each:
//     "?"          -> "ID shakelab-adxl345-bridge,1.0,spi"
//     "R aa n"     -> "OK v0 v1 ..."   read n (1..64) registers from hex address aa
//     "W aa vv"    -> "OK"             write hex value vv to register aa
//     "S 1"        -> "OK", then binary stream frames until "S 0" (no reply to "S 0")
//     errors       -> "ERR <what>"
//   Stream frame, 14 bytes, one FIFO sample each:
//     A5 5A | seq u32 LE | x i16 LE | y i16 LE | z i16 LE | flags u8 | crc8 (poly 0x07 over bytes 2..12)
//   seq counts sensor samples since "S 1"; after a FIFO overflow (INT_SOURCE bit 0) the firmware
//   advances seq by the samples its microsecond timer says were lost and sets flags bit 0.
//
// Wiring (SPI mode 3, 5 MHz): CS -> pin 10, SDO -> MISO, SDA -> MOSI, SCL -> SCK, VS/VDDIO -> 3.3 V.
// The sensor's INT pins are not needed: the loop polls FIFO_STATUS, which at 3200 Hz and a 16-sample
// watermark means a burst every 5 ms. A board with native USB (ATmega32U4, SAMD21, RP2040) is needed:
// 44.8 kB/s of frames is 49 % of a 921600-baud UART and more than a 16 MHz AVR's USB-serial chip keeps up
// with reliably.

#include <SPI.h>

static const uint8_t PIN_CS = 10;
static const uint8_t REG_BW_RATE = 0x2C, REG_INT_SOURCE = 0x30, REG_DATAX0 = 0x32, REG_FIFO_STATUS = 0x39;
static const uint8_t FLAG_OVERFLOW = 0x01;
static const SPISettings SPI_ADXL(5000000, MSBFIRST, SPI_MODE3);

static bool streaming = false;
static uint32_t seq = 0;
static uint32_t t_start_us = 0;
static float odr_hz = 3200.0f;
static char line[40];
static uint8_t line_len = 0;

static uint8_t crc8(const uint8_t *p, uint8_t n) {
  uint8_t c = 0;
  while (n--) {
    c ^= *p++;
    for (uint8_t i = 0; i < 8; i++) c = (c & 0x80) ? (uint8_t)((c << 1) ^ 0x07) : (uint8_t)(c << 1);
  }
  return c;
}

static void read_regs(uint8_t addr, uint8_t *out, uint8_t n) {
  SPI.beginTransaction(SPI_ADXL);
  digitalWrite(PIN_CS, LOW);
  SPI.transfer(0x80 | (n > 1 ? 0x40 : 0x00) | addr);  // read, multi-byte
  for (uint8_t i = 0; i < n; i++) out[i] = SPI.transfer(0x00);
  digitalWrite(PIN_CS, HIGH);
  SPI.endTransaction();
}

static void write_reg(uint8_t addr, uint8_t value) {
  SPI.beginTransaction(SPI_ADXL);
  digitalWrite(PIN_CS, LOW);
  SPI.transfer(addr & 0x3F);
  SPI.transfer(value);
  digitalWrite(PIN_CS, HIGH);
  SPI.endTransaction();
}

static uint8_t reg(uint8_t addr) {
  uint8_t v;
  read_regs(addr, &v, 1);
  return v;
}

static void send_frame(const uint8_t *xyz6, uint8_t flags) {
  uint8_t f[14];
  f[0] = 0xA5;
  f[1] = 0x5A;
  f[2] = seq & 0xFF;
  f[3] = (seq >> 8) & 0xFF;
  f[4] = (seq >> 16) & 0xFF;
  f[5] = (seq >> 24) & 0xFF;
  for (uint8_t i = 0; i < 6; i++) f[6 + i] = xyz6[i];  // the sensor's own little-endian order
  f[12] = flags;
  f[13] = crc8(f + 2, 11);
  Serial.write(f, sizeof f);
  seq++;
}

static void stream_step() {
  uint8_t entries = reg(REG_FIFO_STATUS) & 0x3F;
  if (entries == 0) return;
  uint8_t flags = 0;
  if (reg(REG_INT_SOURCE) & 0x01) {
    // the FIFO overflowed: move seq to where the timer says the sensor is, minus what is queued
    uint32_t expected = (uint32_t)((micros() - t_start_us) * (double)odr_hz * 1e-6);
    if (expected > seq + entries) seq = expected - entries;
    flags = FLAG_OVERFLOW;
  }
  while (entries--) {
    if (Serial.availableForWrite() < 14) return;  // host not reading: leave the rest in the FIFO
    uint8_t xyz[6];
    read_regs(REG_DATAX0, xyz, 6);  // each 6-byte burst pops one FIFO entry
    send_frame(xyz, flags);
    flags = 0;
  }
}

static uint8_t hexval(const char *s) { return (uint8_t)strtoul(s, nullptr, 16); }

static void command(char *cmd) {
  if (streaming) {
    if (strcmp(cmd, "S 0") == 0) streaming = false;
    return;  // while streaming only "S 0" is heard
  }
  char *tok = strtok(cmd, " ");
  if (!tok) return;
  if (strcmp(tok, "?") == 0) {
    Serial.print("ID shakelab-adxl345-bridge,1.0,spi\n");
  } else if (strcmp(tok, "R") == 0) {
    char *a = strtok(nullptr, " "), *n = strtok(nullptr, " ");
    uint8_t addr = a ? hexval(a) : 0xFF, cnt = n ? (uint8_t)atoi(n) : 0;
    if (!a || !n || addr > 0x3F || cnt < 1 || cnt > 64 || addr + cnt > 64) {
      Serial.print("ERR bad arguments: register range outside 0x00..0x3F or n outside 1..64\n");
      return;
    }
    uint8_t buf[64];
    read_regs(addr, buf, cnt);
    Serial.print("OK");
    for (uint8_t i = 0; i < cnt; i++) {
      Serial.print(buf[i] < 16 ? " 0" : " ");
      Serial.print(buf[i], HEX);
    }
    Serial.print("\n");
  } else if (strcmp(tok, "W") == 0) {
    char *a = strtok(nullptr, " "), *v = strtok(nullptr, " ");
    if (!a || !v || hexval(a) > 0x3F) {
      Serial.print("ERR bad arguments: register 0x00..0x3F, value 0x00..0xFF\n");
      return;
    }
    write_reg(hexval(a), hexval(v));
    Serial.print("OK\n");
  } else if (strcmp(tok, "S") == 0) {
    char *v = strtok(nullptr, " ");
    if (v && strcmp(v, "1") == 0) {
      if (!(reg(0x2D) & 0x08)) { Serial.print("ERR sensor in standby (POWER_CTL measure bit clear)\n"); return; }
      if ((reg(0x38) >> 6) != 0x02) { Serial.print("ERR FIFO not in stream mode (FIFO_CTL bits 7:6 must be 10)\n"); return; }
      odr_hz = 3200.0f / (float)(1u << (15 - (reg(REG_BW_RATE) & 0x0F)));
      while (reg(REG_FIFO_STATUS) & 0x3F) { uint8_t d[6]; read_regs(REG_DATAX0, d, 6); }  // start empty
      (void)reg(REG_INT_SOURCE);
      Serial.print("OK\n");
      seq = 0;
      t_start_us = micros();
      streaming = true;
    }
  } else {
    Serial.print("ERR unknown command\n");
  }
}

void setup() {
  pinMode(PIN_CS, OUTPUT);
  digitalWrite(PIN_CS, HIGH);
  SPI.begin();
  Serial.begin(921600);
}

void loop() {
  while (Serial.available()) {
    char c = (char)Serial.read();
    if (c == '\n') {
      line[line_len] = 0;
      command(line);
      line_len = 0;
    } else if (c != '\r' && line_len < sizeof line - 1) {
      line[line_len++] = c;
    }
  }
  if (streaming) stream_step();
}
