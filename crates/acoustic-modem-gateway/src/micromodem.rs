//! WHOI Micro-Modem NMEA driver (in progress).
