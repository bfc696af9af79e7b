/* The MPS2 AN386's interrupt lines the firmware uses (QEMU's mps2.c:
   UART0 RX is IRQ 0, its TX IRQ 1); every other line is the default
   handler. */
PROVIDE(UART0RX = DefaultHandler);
PROVIDE(UART0TX = DefaultHandler);
