# pyvisa-sim description of the HP 6032A (603xA command language, not SCPI), for pure
# protocol tests of drivers/hp6032a.py:
#     pyvisa.ResourceManager(f"{sim_targets.supply.HP6032A_YAML}@sim")
# Settings are stored and read back; measurements and status are fixed replies (VOUT?
# deliberately without its header, IOUT? with it, as the unit may send either).
# Approximation: pyvisa-sim has one code for every refused message, so an unknown string
# and an out-of-range setting both leave ERR 3 (the real unit reports 3 and 5).
# For the instrument's behaviour (status latches, OV, foldback, codes 1-8) use
# sim_targets.supply.Hp6032aModel behind SimVisaLibrary instead.
spec: "1.1"
devices:
  HP6032A:
    eom:
      GPIB INSTR:
        q: "\n"
        r: "\r\n"
    error:
      error_queue:
        - q: "ERR?"
          default: "ERR 0"
          command_error: "ERR 3"
    dialogues:
      - q: "ID?"
        r: "HP6032A"
      - q: "TEST?"
        r: "0"
      - q: "VOUT?"
        r: "27.998"
      - q: "IOUT?"
        r: "IOUT 1.2345"
      - q: "STS?"
        r: "STS 1"
      - q: "ASTS?"
        r: "ASTS 3"
      - q: "FAULT?"
        r: "FAULT 0"
      - q: "RST"
      - q: "CLR"
    properties:
      vset:
        default: 0.0
        getter:
          q: "VSET?"
          r: "VSET {:.3f}"
        setter:
          q: "VSET {:.3f}"
        specs:
          min: 0
          max: 61.425
          type: float
      iset:
        default: 0.0
        getter:
          q: "ISET?"
          r: "ISET {:.4f}"
        setter:
          q: "ISET {:.3f}"
        specs:
          min: 0
          max: 51.1875
          type: float
      vmax:
        default: 61.425
        getter:
          q: "VMAX?"
          r: "VMAX {:.3f}"
        setter:
          q: "VMAX {:.3f}"
        specs:
          min: 0
          max: 61.425
          type: float
      imax:
        default: 51.1875
        getter:
          q: "IMAX?"
          r: "IMAX {:.4f}"
        setter:
          q: "IMAX {:.3f}"
        specs:
          min: 0
          max: 51.1875
          type: float
      output:
        default: 1
        getter:
          q: "OUT?"
          r: "OUT {:d}"
        setter:
          q: "OUT {:d}"
        specs:
          valid: [0, 1]
          type: int
      foldback:
        default: 0
        getter:
          q: "FOLD?"
          r: "FOLD {:d}"
        setter:
          q: "FOLD {:d}"
        specs:
          valid: [0, 1, 2]
          type: int
      delay:
        default: 0.5
        getter:
          q: "DLY?"
          r: "DLY {:.3f}"
        setter:
          q: "DLY {:.3f}"
        specs:
          min: 0
          max: 32
          type: float
      unmask:
        default: 0
        getter:
          q: "UNMASK?"
          r: "UNMASK {:d}"
        setter:
          q: "UNMASK {:d}"
        specs:
          min: 0
          max: 511
          type: int
resources:
  GPIB0::5::INSTR:
    device: HP6032A
