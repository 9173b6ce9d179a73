# gpcd on the paper's rig (Chemori & Touati 2013, §2.1): a MicroStrain FAS-G inclinometer on a
# serial line, the Maxon EC-powermax 30's incremental encoder on a Linux counter, and the drive's
# analog set value from an IIO DAC. Values marked CHECK are this rig's and must be measured or
# read from its data sheets before the motor is armed. Commission in order (README, "Wiring a
# rig"): gpcd probe -> gpcd jog -> gpcd start --dry-run -> gpcd start + gpcd arm.
plant:                  # Table 1: the model the gain is designed on
  m1: 3.30810
  m2: 3.33081
  l1: 0.06
  l2: 0.044
  i1: 0.0314683
  i2: 0.0004176
  g: 9.81
controller:
  period_s: 0.01        # T; the paper gives none (see README, errata)
  horizon: 40
  lambda: 40
  terminal_weight: [1, 1, 1]
motor:
  # CHECK: N m per volt at the drive's set-value input = the drive's current per volt (its
  # analog input scaling) x the motor's torque constant.
  torque_per_volt: 0.25
  voltage_limit: 10.0   # torque limit = 2.5 N m
  sign: 1               # flip as `gpcd jog` says
safety:
  arming: manual        # a person holds the pendulum upright, then `gpcd arm`
  engage_tilt_deg: 5    # engage only near upright on a real rig
  max_tilt_deg: 25
  max_wheel_speed_rad_s: 500   # CHECK: below the motor's rated speed
  sensor_timeout_s: 0.05
  max_overruns: 10
drivers:
  inclinometer:
    kind: serial
    port: /dev/serial/by-id/usb-FTDI_FT232R_USB_UART-if00-port0   # CHECK: ls /dev/serial/by-id
    baudrate: 115200     # CHECK: the sensor's configured rate
    exclusive: true      # refuse a port another program has open
    low_latency: true    # ASYNC_LOW_LATENCY where the adapter has it (FTDI: 16 ms -> 1 ms)
    # The FAS-G's frame is not public: describe what your sensor sends. This is a common shape
    # (header 55 53, a little-endian int16 in hundredths of a degree, a CRC-16/MODBUS); a
    # logic analyser or `gpcd probe` with bad_bytes at 0 confirms it.
    format: binary
    header: "55 53"
    frame_length: 8
    field: {offset: 2, type: int16le, scale: 0.01}   # degrees = raw x scale
    checksum: crc16-modbus   # none | sum8 | xor8 | crc16-modbus, over the bytes before it
    poll: ""             # hex bytes written each cycle for a request/response sensor
    offset_deg: 0.0      # CHECK: the reading with the body upright (gpcd probe)
    sign: 1              # CHECK: tilting towards the positive side must raise theta1
    # An ASCII sensor instead: format: ascii, with pattern: 'X=([-+0-9.]+)' (default: the
    # first number on each line).
  encoder:
    kind: counter
    path: /sys/bus/counter/devices/counter0/count0/count   # CHECK: the quadrature channel
    counts_per_rev: 2000 # CHECK: encoder lines x 4 (quadrature), per wheel revolution
    sign: 1              # CHECK with gpcd probe (turn the wheel by hand), then gpcd jog
    # ceiling / floor / count_mode are read from the sibling files; set ceiling here if the
    # counter has none. A count in "range limit" mode must be preset between its limits.
  # The encoder over CAN instead (an EPOS drive's position actual value 0x6064 in TPDO1):
  # encoder:
  #   kind: can
  #   interface: socketcan
  #   channel: can0
  #   bitrate: 1000000   # ip link set can0 up type can bitrate 1000000
  #   node_id: 1
  #   type: int32        # uint32 + range: for a CiA 406 encoder (0x6004, range 0x6002)
  #   counts_per_rev: 2000
  #   sync: false        # true: the host sends SYNC each cycle for synchronous TPDOs
  #   heartbeat_timeout_s: 0.5
  motor:
    kind: iio-dac
    path: /sys/bus/iio/devices/iio:device0/out_voltage0_raw   # CHECK: the DAC channel
    raw_range: [0, 4095] # a 12-bit DAC
    # scale and offset come from out_voltage0_scale / out_voltage_scale and out_voltage0_offset;
    # a unipolar DAC behind a level-shifting amplifier also needs zero_raw (the code giving 0 V
    # at the drive) and amplifier_gain (drive volts per DAC volt).
  # The motor over CAN instead (an EPOS in current mode; set its RPDO timeout so it stops when
  # this host dies):
  # motor:
  #   kind: can
  #   interface: socketcan
  #   channel: can0
  #   node_id: 1
  #   mode: current      # current: mA via torque_constant_nm_per_a; torque: per mille of rated
  #   torque_constant_nm_per_a: 0.0136   # CHECK: the motor's data sheet
  #   type: int16
runtime:
  realtime: {enabled: true, priority: 80, lock_memory: true}
  # Named explicitly so that the service and an operator's shell (gpcd status, arm, stop) agree:
  # these are systemd's RuntimeDirectory= and StateDirectory= of systemd/gpcd.service.
  runtime_dir: /run/gpcd     # pid file and control socket
  state_dir: /var/lib/gpcd   # the latched fault
  # telemetry: {path: /var/log/gpcd/telemetry.csv, max_bytes: 100000000, keep: 5}
