//! navstack's acoustic-modem-gateway: the only link between vehicles' buses in the field (DESIGN 1.1, 5.6).
//!
//! A gateway takes `acoustic/tx/<node>` from its vehicle's bus to the modem, and puts what the modem
//! hears on `acoustic/rx/<node>`, with the time of arrival and, where the modem measures it, the travel
//! time, so that the processes above it cannot tell a modem from the emulator.
//!
//! The protocol drivers are sans-IO state machines behind one contract, [`driver::ModemDriver`]: bytes
//! from the modem in, bytes to the modem out, [`driver::ModemEvent`]s up, with time passed in. They never
//! read a clock, open a port or sleep, so every dialogue is tested without a modem.
//!
//! - [`micromodem`]: WHOI Micro-Modem 1 and 2, NMEA 0183 sentences (`$CCCYC`, `$CADRQ`, `$CCTXD`,
//!   `$CARXD`, `$CACST`, `$CCMPC`/`$CAMPR`, …).
//! - [`evologics`]: EvoLogics S2C, AT commands in command or data mode (`AT*SENDIMS`, `RECVIMS`,
//!   `DELIVEREDIM`, `AT?T`, …).
//!
//! Around them, [`node`]: the gateway as a node of the bus's driver (frames between the bus and the
//! driver, the link's state and counters on the bus), still sans-IO. The process (navstack's
//! `processes` and `device` modules) adds the TCP or serial link to the modem and the bus.
//!
//! The gateway speaks node addresses, the node table's ([`wire::table`]): 0 for the beacon, j + 1 for
//! the j-th AUV. Both modems reserve address 0 (the Micro-Modem's broadcast, an address the S2C
//! refuses), so on the wire node n is modem address n + 1.

pub mod driver;
pub mod evologics;
pub mod micromodem;
pub mod node;
