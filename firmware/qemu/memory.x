/* MPS2 AN386 (as QEMU's mps2-an386 models it): 4 MiB of ZBT SSRAM for
   code at 0x0, 4 MiB for data at 0x2000_0000. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 4096K
  RAM   : ORIGIN = 0x20000000, LENGTH = 4096K
}
