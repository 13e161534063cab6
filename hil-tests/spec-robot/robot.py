#!/usr/bin/env python3
"""Endoscope-holder emulator speaking the robot link of the Autoscope wire protocol v1.
Written only from docs/protocol.md.  Standard library only.
  python3 robot.py --selftest | --pty | --port PATH
"""
import math, os, select, struct, sys, time, tty, termios

VERSION = 1
CONTROL_LINK_ENCODED_LEN = 73          # decoder capacity N (robot link messages fit)

# ---------------------------------------------------------------- CRC-32C
def _crc_table():
    t = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ 0x82F63B78 if c & 1 else c >> 1
        t.append(c)
    return t
_CRC_T = _crc_table()

def crc32c(data):
    c = 0xFFFFFFFF
    for b in data:
        c = _CRC_T[(c ^ b) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF

# ---------------------------------------------------------------- COBS
def cobs_encode(data):
    out, block = bytearray(), bytearray()
    for b in data:
        if b == 0:
            out.append(len(block) + 1); out += block; block = bytearray()
        else:
            block.append(b)
            if len(block) == 254:
                out.append(255); out += block; block = bytearray()
    out.append(len(block) + 1); out += block
    return bytes(out)

def cobs_decode(data):
    """Return decoded bytes or None (BadCobs)."""
    out, i, n = bytearray(), 0, len(data)
    while i < n:
        code = data[i]
        if code == 0 or i + code > n:
            return None
        out += data[i + 1:i + code]
        i += code
        if code < 255 and i < n:
            out.append(0)
    return bytes(out)

# ---------------------------------------------------------------- frames
def build_frame(typ, seq, payload=b''):
    f = struct.pack('<BBH', VERSION, typ, seq & 0xFFFF) + payload
    return f + struct.pack('<I', crc32c(f))

def wire(typ, seq, payload=b''):
    return cobs_encode(build_frame(typ, seq, payload)) + b'\x00'

def check_frame(dec):
    """Decoded candidate -> 'TooShort' / 'BadCrc' / None (CRC ok)."""
    if len(dec) < 8:
        return 'TooShort'
    if struct.unpack('<I', dec[-4:])[0] != crc32c(dec[:-4]):
        return 'BadCrc'
    return None

class FrameDecoder:
    """Each 0x00 closes a candidate; on failure retry from each later byte."""
    def __init__(self, cap=CONTROL_LINK_ENCODED_LEN):
        self.cap, self.buf, self.over = cap, bytearray(), False

    def feed(self, data):
        for b in data:
            if b != 0:
                self.buf.append(b)
                if len(self.buf) > self.cap:
                    if not self.over:
                        self.over = True
                        yield 'Overlong'
                    self.buf = self.buf[-(self.cap // 2):]
                continue
            cand, self.buf, self.over = bytes(self.buf), bytearray(), False
            if not cand:
                continue                      # empty frame (extra delimiter)
            first_err = None
            for start in range(len(cand)):
                dec = cobs_decode(cand[start:])
                err = 'BadCobs' if dec is None else check_frame(dec)
                if err is None:
                    if start:
                        log('skipped %d garbage bytes before a frame' % start)
                    yield dec
                    break
                first_err = first_err or err
            else:
                yield first_err

# ---------------------------------------------------------------- message types
KNOWN_TYPES = set(range(0x10, 0x1A)) | {0x20, 0x21, 0x22, 0x30} | set(range(0x40, 0x47)) \
    | set(range(0x50, 0x56)) | {0x60, 0x61, 0x62}
# robot link layouts (struct format of the payload)
LAYOUT = {0x10: '<H', 0x11: '<H', 0x12: '<H', 0x13: '<H', 0x14: '<H', 0x15: '<H',
          0x16: '<', 0x17: '<6i', 0x18: '<', 0x19: '<', 0x20: '<HB', 0x21: '<HBB',
          0x22: '<iiiBBH'}
ROBOT_RX = set(range(0x10, 0x1A))        # controller -> robot
MOVE_LEFT, STOP, SET_LIMIT, HEARTBEAT, STATUS_REQ = 0x10, 0x16, 0x17, 0x18, 0x19
ACK, NACK, STATUS = 0x20, 0x21, 0x22
NACK_INVALID, NACK_LIMIT, NACK_FAULT, NACK_NO_LIMITS, NACK_UNSUPPORTED = 1, 2, 3, 4, 5

def parse_payload(typ, payload):
    """-> (fields tuple, None) or (None, 'BadLength'/'InvalidField')."""
    fmt = LAYOUT[typ]
    if len(payload) != struct.calcsize(fmt):
        return None, 'BadLength'
    f = struct.unpack(fmt, payload)
    if 0x10 <= typ <= 0x15 and not 1 <= f[0] <= 1000:
        return None, 'InvalidField(speed)'
    if typ == SET_LIMIT:
        for ax, name in ((0, 'pan'), (2, 'tilt'), (4, 'insertion')):
            if f[ax] > f[ax + 1]:
                return None, 'InvalidField(%s_min)' % name
    if typ == 0x22 and (f[3] > 1 or f[4] & ~0x3F or f[5] & ~0x3F):
        return None, 'InvalidField'
    return f, None

# ---------------------------------------------------------------- robot model
# joints: 0 pan (mdeg), 1 tilt (mdeg), 2 insertion (um); rates in units/s, units/s^2
VMAX = (20000.0, 20000.0, 30000.0)
ACC = (100000.0, 100000.0, 100000.0)     # normal acceleration / deceleration
QUICK = (1000000.0, 1000000.0, 1000000.0)  # quick-stop deceleration (1000 deg/s^2, 1 m/s^2)
HW = ((-60000, 60000), (-50000, 50000), (20000, 200000))
START = (0.0, 0.0, 70000.0)
MOVES = {0x10: (0, -1), 0x11: (0, +1), 0x12: (1, +1), 0x13: (1, -1), 0x14: (2, +1), 0x15: (2, -1)}
WATCHDOG_S, BRAKE_MARGIN_S = 0.100, 0.010
F_WATCHDOG, F_JOINT_LIMIT, F_NO_LIMITS = 0x01, 0x02, 0x10

def log(msg):
    print('robot: ' + msg, file=sys.stderr, flush=True)

class Robot:
    def __init__(self):
        self.p, self.v = list(START), [0.0, 0.0, 0.0]
        self.target, self.quick = [0.0, 0.0, 0.0], False
        self.limits = None                    # ((min,max),)*3 after SET_LIMIT
        self.watchdog = False
        self.last_rx = None                   # time of the last valid robot-link frame
        self.seq = 0

    def next_seq(self):
        s = self.seq; self.seq = (self.seq + 1) & 0xFFFF
        return s

    def bounds(self, j):
        lo, hi = HW[j]
        if self.limits:
            lo, hi = max(lo, self.limits[j][0]), min(hi, self.limits[j][1])
        return lo, hi

    def pose(self):
        return [int(round(x)) for x in self.p]

    def at_end(self, j, sign):
        """(set-limit end reached, hardware end reached) in direction sign."""
        q = self.pose()[j]
        lim = self.limits[j] if self.limits else None
        if sign > 0:
            l = lim is not None and q >= lim[1]
            h = q >= HW[j][1] and (lim is None or HW[j][1] < lim[1])
        else:
            l = lim is not None and q <= lim[0]
            h = q <= HW[j][0] and (lim is None or HW[j][0] > lim[0])
        return l, h

    def status(self):
        reached = faults = 0
        for j in range(3):
            for k, sign in ((0, -1), (1, +1)):
                l, h = self.at_end(j, sign)
                if l: reached |= 1 << (2 * j + k)
                if h: faults |= F_JOINT_LIMIT
        if self.watchdog: faults |= F_WATCHDOG
        if self.limits is None: faults |= F_NO_LIMITS
        moving = 1 if any(v != 0.0 for v in self.v) else 0
        pan, tilt, ins = self.pose()
        return wire(STATUS, self.next_seq(),
                    struct.pack('<iiiBBH', pan, tilt, ins, moving, reached, faults))

    def answer(self, seq, typ, reason=None):
        if reason is None:
            return wire(ACK, self.next_seq(), struct.pack('<HB', seq, typ)) + self.status()
        return wire(NACK, self.next_seq(), struct.pack('<HBB', seq, typ, reason)) + self.status()

    def rest(self):
        self.target = [0.0, 0.0, 0.0]

    def handle(self, frame, now):
        ver, typ, seq = struct.unpack('<BBH', frame[:4])
        payload = frame[4:-4]
        if ver != VERSION:
            log('BadVersion %d' % ver); return b''
        if typ not in KNOWN_TYPES:
            log('UnknownType 0x%02x' % typ); return b''
        if typ not in ROBOT_RX:
            log('frame 0x%02x not for the robot -> NACK 5' % typ)
            return self.answer(seq, typ, NACK_UNSUPPORTED)
        f, err = parse_payload(typ, payload)
        if err:
            log('0x%02x seq %d: %s -> NACK 1' % (typ, seq, err))
            return self.answer(seq, typ, NACK_INVALID)
        self.last_rx = now
        if typ == STATUS_REQ:
            return self.status()
        if typ == HEARTBEAT:
            self.rest(); return self.answer(seq, typ)
        if typ == STOP:
            self.rest(); self.quick = True; self.watchdog = False
            return self.answer(seq, typ)
        if typ == SET_LIMIT:
            self.limits = ((f[0], f[1]), (f[2], f[3]), (f[4], f[5]))
            self.watchdog = False
            return self.answer(seq, typ)
        j, sign = MOVES[typ]
        if self.limits is None:
            self.rest(); return self.answer(seq, typ, NACK_NO_LIMITS)
        if any(self.at_end(j, sign)):
            self.rest(); return self.answer(seq, typ, NACK_LIMIT)
        self.target = [0.0, 0.0, 0.0]
        self.target[j] = sign * f[0] / 1000.0 * VMAX[j]
        self.quick = False
        return self.answer(seq, typ)

    def step(self, dt, now):
        if self.last_rx is not None:
            silence = now - self.last_rx
            brake = max(abs(self.v[j]) / QUICK[j] for j in range(3))
            if silence + brake + BRAKE_MARGIN_S >= WATCHDOG_S and \
                    (any(self.target) or any(self.v)):
                self.rest(); self.quick = True
            if silence >= WATCHDOG_S and not self.watchdog:
                self.watchdog = True
                log('watchdog stop after %.1f ms of silence' % (silence * 1e3))
        for j in range(3):
            self.step_joint(j, dt)

    def step_joint(self, j, dt):
        p, v = self.p[j], self.v[j]
        lo, hi = self.bounds(j)
        cap_hi = math.sqrt(2 * ACC[j] * max(hi - p, 0.0))
        cap_lo = -math.sqrt(2 * ACC[j] * max(p - lo, 0.0))
        want = min(max(self.target[j], cap_lo), cap_hi)
        over_cap = v > cap_hi or v < cap_lo
        if abs(want) < abs(v) or want * v < 0:
            rate = QUICK[j] if (self.quick or over_cap) else ACC[j]
        else:
            rate = ACC[j]
        v += max(-rate * dt, min(rate * dt, want - v))
        np_ = p + v * dt
        if v > 0 and np_ >= hi - 0.5:
            np_, v = (hi if p <= hi else p), 0.0
        elif v < 0 and np_ <= lo + 0.5:
            np_, v = (lo if p >= lo else p), 0.0
        self.p[j], self.v[j] = np_, v

# ---------------------------------------------------------------- serving
def serve(fd):
    dec, robot = FrameDecoder(), Robot()
    os.write(fd, b'\x00')                     # a sender may emit an extra 0x00 when a link opens
    last = time.monotonic()
    while True:
        r, _, _ = select.select([fd], [], [], 0.001)
        now = time.monotonic()
        robot.step(now - last, now)
        last = now
        if not r:
            continue
        try:
            data = os.read(fd, 4096)
        except OSError as e:
            log('read error: %s' % e); time.sleep(0.01); continue
        out = bytearray()
        for ev in dec.feed(data):
            if isinstance(ev, bytes):
                out += robot.handle(ev, now)
            else:
                log('decode error: %s' % ev)
        if out:
            os.write(fd, bytes(out))

def open_port(path):
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    tty.setraw(fd)
    attrs = termios.tcgetattr(fd)
    attrs[4] = attrs[5] = termios.B115200
    attrs[2] |= termios.CLOCAL | termios.CREAD
    termios.tcsetattr(fd, termios.TCSANOW, attrs)
    return fd

# ---------------------------------------------------------------- self-test
GOLDEN = """\
MOVE_LEFT: 04 01 10 01 07 f4 01 59 10 06 12 00
MOVE_RIGHT: 04 01 11 02 07 e8 03 de d5 55 45 00
MOVE_UP: 04 01 12 03 02 01 05 56 b8 9a 36 00
MOVE_DOWN: 04 01 13 04 02 fa 05 6f 2a e2 fa 00
MOVE_FORWARD: 04 01 14 05 02 64 05 61 17 0c bf 00
MOVE_BACK: 04 01 15 06 07 e7 03 60 50 4b 39 00
STOP_MANIPULATION: 04 01 16 07 05 a7 a3 5c 4e 00
SET_LIMIT: 04 01 17 08 07 d0 8a ff ff 30 75 01 07 e0 b1 ff ff a8 61 01 03 40 9c 01 01 03 71 02 05 55 29 e5 18 00
HEARTBEAT: 04 01 18 09 05 ff f9 67 53 00
ROBOT_STATUS_REQUEST: 09 01 19 ff ff 9c 47 0e 76 00
ACK: 04 01 20 64 02 07 06 16 8f 75 7a d8 00
NACK: 04 01 21 65 02 02 07 11 02 50 4b 42 34 00
ROBOT_STATUS: 04 01 22 66 03 30 75 01 08 1e fb ff ff 0c 75 01 03 01 02 01 05 80 2f 95 5b 00
ARM: 04 01 40 01 05 d1 f9 e5 41 00
CONSOLE_HEARTBEAT: 04 01 46 07 05 f4 5e 9b f9 00
FRAME_CHUNK: 04 01 61 29 02 11 01 01 01 02 10 01 01 05 01 02 fe ff 05 3f 11 41 ce 00
"""

def selftest():
    ok = True
    def check(cond, what):
        nonlocal ok
        print(('PASS ' if cond else 'FAIL ') + what); ok &= bool(cond)
    check(crc32c(b'123456789') == 0xE3069283, 'CRC-32C check value 0xE3069283')
    for line in GOLDEN.splitlines():
        name, hexs = line.split(':')
        w = bytes.fromhex(hexs)
        frames = [e for e in FrameDecoder(2065).feed(w)]
        good = len(frames) == 1 and isinstance(frames[0], bytes)
        if not good:
            check(False, '%s decodes' % name); continue
        fr = frames[0]
        ver, typ, seq = struct.unpack('<BBH', fr[:4])
        desc = 'seq %d' % seq
        if typ in LAYOUT:                     # robot link: parse into fields and rebuild
            f, err = parse_payload(typ, fr[4:-4])
            if err:
                check(False, '%s parses (%s)' % (name, err)); continue
            rebuilt = wire(typ, seq, struct.pack(LAYOUT[typ], *f))
            desc += ' fields %s' % (f,)
        else:
            rebuilt = wire(typ, seq, fr[4:-4])
        check(ver == 1 and rebuilt == w, '%s round trip byte for byte (%s)' % (name, desc))
    # spot checks of field values named by the spec
    check(wire(MOVE_LEFT, 1, struct.pack('<H', 500)) == bytes.fromhex(GOLDEN.splitlines()[0].split(':')[1]),
          'MOVE_LEFT built from speed 500, seq 1')
    check(wire(STATUS_REQ, 0xFFFF) == bytes.fromhex('09 01 19 ff ff 9c 47 0e 76 00'),
          'ROBOT_STATUS_REQUEST built from seq 0xFFFF')
    # decoder robustness
    hb = bytes.fromhex('04 01 18 09 05 ff f9 67 53 00')
    ev = list(FrameDecoder().feed(b'\x00\x00\x13\x37\xaa' + hb))
    check(ev == [build_frame(HEARTBEAT, 9)], 'garbage glued in front is skipped, frame recovered')
    bad = bytearray(hb); bad[5] ^= 0x01
    ev = list(FrameDecoder().feed(bytes(bad) + hb))
    check(ev[-1] == build_frame(HEARTBEAT, 9) and ev[0] == 'BadCrc', 'bad CRC rejected, next frame ok')
    ev = list(FrameDecoder().feed(b'\x01' * 200 + b'\x00' + hb))
    check(ev[0] == 'Overlong' and ev[-1] == build_frame(HEARTBEAT, 9), 'overlong reported once, then ok')
    big = bytes(range(1, 256)) * 3
    check(cobs_decode(cobs_encode(big)) == big, 'COBS round trip over 254-byte blocks')
    print('selftest: ' + ('ALL PASS' if ok else 'FAILURES'))
    return 0 if ok else 1

def main(argv):
    if '--selftest' in argv:
        return selftest()
    if '--pty' in argv:
        master, slave = os.openpty()
        tty.setraw(slave)
        print(os.ttyname(slave), flush=True)
        fd = master                           # slave kept open so the master never sees EIO
    elif '--port' in argv:
        fd = open_port(argv[argv.index('--port') + 1])
    else:
        print(__doc__, file=sys.stderr); return 2
    try:
        serve(fd)
    except KeyboardInterrupt:
        return 0

if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
