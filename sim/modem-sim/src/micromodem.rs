//! A simulated WHOI Micro-Modem (in progress).
