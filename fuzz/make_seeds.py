#!/usr/bin/env python3
"""Hand-made seed inputs for the fuzz targets (standard library only).

Writes small TIFF/BigTIFF files of every layout the frame source reads
(classic and BigTIFF, both byte orders, every sample type, contiguous and
scattered strips, deflate / LZW / PackBits, predictor 2, tiles, ImageJ
hyperstacks and the ImageJ >4 GB layout, OME-XML, Micro-Manager JSON, a
thumbnail page) plus broken ones (truncated, lying IFD offsets, counts and
sizes, a directory loop), and metadata texts, into fuzz/corpus/<target>/.
The seeds made from `smlm simulate` output are added by scripts/fuzz-seeds.

Usage: python3 fuzz/make_seeds.py [CORPUS_DIR]   (default: fuzz/corpus)
"""
import os
import struct
import sys
import zlib

# TIFF field types
BYTE, ASCII, SHORT, LONG, RATIONAL, LONG8 = 1, 2, 3, 4, 5, 16
TYPE_SIZE = {BYTE: 1, ASCII: 1, SHORT: 2, LONG: 4, RATIONAL: 8, LONG8: 8, 7: 1}
TYPE_FMT = {BYTE: "B", ASCII: "B", SHORT: "H", LONG: "I", LONG8: "Q", 7: "B"}

SAMPLES = {  # name: (SampleFormat, BitsPerSample, struct code)
    "u8": (1, 8, "B"), "i8": (2, 8, "b"), "u16": (1, 16, "H"), "i16": (2, 16, "h"),
    "u32": (1, 32, "I"), "i32": (2, 32, "i"), "f32": (3, 32, "f"), "f64": (3, 64, "d"),
}


def pixels(w, h, kind, bo, seed=0):
    """w*h samples of type `kind` in byte order `bo`, as bytes."""
    code = SAMPLES[kind][2]
    vals = []
    for i in range(w * h):
        v = (i * 37 + seed * 11) % 120 + 100
        vals.append(float(v) + 0.25 if code in "fd" else v - (150 if code in "bhi" else 0))
    return struct.pack(bo + code * len(vals), *vals)


def packbits(data):
    out = bytearray()
    for i in range(0, len(data), 128):
        chunk = data[i:i + 128]
        out.append(len(chunk) - 1)
        out += chunk
    return bytes(out)


def lzw(data):
    """TIFF LZW (MSB-first codes, Clear 256, EOI 257, early change)."""
    out, acc, nacc = bytearray(), 0, 0

    def emit(code, width):
        nonlocal acc, nacc
        acc = (acc << width) | code
        nacc += width
        while nacc >= 8:
            nacc -= 8
            out.append((acc >> nacc) & 0xFF)

    table = {bytes([i]): i for i in range(256)}
    nxt, width = 258, 9
    emit(256, width)
    w = b""
    for b in data:
        wc = w + bytes([b])
        if wc in table:
            w = wc
            continue
        emit(table[w], width)
        table[wc] = nxt
        nxt += 1
        if nxt + 1 >= (1 << width):
            width += 1
        if nxt >= 4094:
            emit(256, width)
            table = {bytes([i]): i for i in range(256)}
            nxt, width = 258, 9
        w = bytes([b])
    if w:
        emit(table[w], width)
    emit(257, width)
    if nacc:
        out.append((acc << (8 - nacc)) & 0xFF)
    return bytes(out)


def predict(data, w, h, kind, bo):
    """Horizontal differencing (predictor 2) of integer samples."""
    code = SAMPLES[kind][2]
    n = struct.calcsize(code)
    vals = list(struct.unpack(bo + code * (len(data) // n), data))
    mask = (1 << (8 * n)) - 1
    out = []
    for r in range(h):
        row = vals[r * w:(r + 1) * w]
        out += [row[0]] + [(row[c] - row[c - 1]) & mask for c in range(1, w)]
    ucode = code.upper() if code in "bhi" else code
    return struct.pack(bo + ucode * len(out), *out)


def build(pages, big=False, bo="<", first_ifd=None, next_override=None):
    """A TIFF file. Each page: dict(tags={tag: (type, [values])}, chunks=[bytes],
    tiled=bool). Strip/tile offsets and byte counts are filled in."""
    out = bytearray()
    out += (b"II" if bo == "<" else b"MM")
    if big:
        out += struct.pack(bo + "HHHQ", 43, 8, 0, 0)
    else:
        out += struct.pack(bo + "HI", 42, 0)
    ifd_ptr_at = 8 if big else 4
    ifds = []
    for k, pg in enumerate(pages):
        offs, cnts = [], []
        # "reverse": strips stored backwards, listed in row order (not back to back)
        rev = pg.get("reverse", False)
        for c in (pg["chunks"][::-1] if rev else pg["chunks"]):
            if len(out) % 2:
                out.append(0)
            offs.append(len(out))
            cnts.append(len(c))
            out += c
        if rev:
            offs, cnts = offs[::-1], cnts[::-1]
        tags = dict(pg["tags"])
        ot, ct = (324, 325) if pg.get("tiled") else (273, 279)
        otyp = LONG8 if big else LONG
        tags.setdefault(ot, (otyp, offs))
        tags.setdefault(ct, (otyp, cnts))
        # out-of-line values first, then the IFD
        entries = []
        inline = 8 if big else 4
        for tag in sorted(tags):
            typ, vals = tags[tag]
            if typ == RATIONAL:
                raw = b"".join(struct.pack(bo + "II", *v) for v in vals)
                count = len(vals)
            elif typ == ASCII or (typ in (BYTE, 7) and isinstance(vals, (bytes, bytearray))):
                raw = bytes(vals)
                count = len(raw)
            else:
                raw = struct.pack(bo + TYPE_FMT[typ] * len(vals), *vals)
                count = len(vals)
            if len(raw) <= inline:
                field = raw.ljust(inline, b"\0")
            else:
                if len(out) % 2:
                    out.append(0)
                field = struct.pack(bo + ("Q" if big else "I"), len(out))
                out += raw
            entries.append((tag, typ, count, field))
        if len(out) % 2:
            out.append(0)
        here = len(out)
        ifds.append(here)
        struct.pack_into(bo + ("Q" if big else "I"), out, ifd_ptr_at, here if first_ifd is None or k else first_ifd)
        if big:
            out += struct.pack(bo + "Q", len(entries))
            for tag, typ, count, field in entries:
                out += struct.pack(bo + "HHQ", tag, typ, count) + field
            ifd_ptr_at = len(out)
            out += struct.pack(bo + "Q", 0)
        else:
            out += struct.pack(bo + "H", len(entries))
            for tag, typ, count, field in entries:
                out += struct.pack(bo + "HHI", tag, typ, count) + field
            ifd_ptr_at = len(out)
            out += struct.pack(bo + "I", 0)
    if next_override == "loop":
        next_override = ifds[0]
    if next_override is not None:
        struct.pack_into(bo + ("Q" if big else "I"), out, ifd_ptr_at, next_override)
    return bytes(out)


def page(w, h, kind="u16", bo="<", big=False, compression=1, predictor=1, rows_per_strip=None,
         tile=None, extra=None, seed=0, scatter=False):
    fmt, bits, _ = SAMPLES[kind]
    data = pixels(w, h, kind, bo, seed)
    bps = w * struct.calcsize(SAMPLES[kind][2])
    tags = {256: (LONG, [w]), 257: (LONG, [h]), 258: (SHORT, [bits]), 259: (SHORT, [compression]),
            262: (SHORT, [1]), 277: (SHORT, [1]), 339: (SHORT, [fmt])}
    if predictor != 1:
        tags[317] = (SHORT, [predictor])

    def code(raw, cw):
        if predictor == 2:
            raw = predict(raw, cw, len(raw) // (cw * struct.calcsize(SAMPLES[kind][2])), kind, bo)
        return {1: raw, 8: zlib.compress(raw), 5: lzw(raw), 32773: packbits(raw)}[compression]

    chunks = []
    if tile:
        tw, th = tile
        tags[322] = (SHORT, [tw])
        tags[323] = (SHORT, [th])
        size = struct.calcsize(SAMPLES[kind][2])
        for ty in range(0, h, th):
            for tx in range(0, w, tw):
                t = bytearray()
                for r in range(th):
                    row = bytearray(tw * size)
                    if ty + r < h:
                        src = data[(ty + r) * bps + tx * size:(ty + r) * bps + min(w, tx + tw) * size]
                        row[:len(src)] = src
                    t += row
                chunks.append(code(bytes(t), tw))
    else:
        rps = rows_per_strip or h
        tags[278] = (LONG, [rps])
        for r in range(0, h, rps):
            chunks.append(code(data[r * bps:min(h, r + rps) * bps], w))
    if extra:
        tags.update(extra)
    pg = dict(tags=tags, chunks=chunks, tiled=bool(tile))
    if scatter and tile is None and len(chunks) > 1:
        pg["reverse"] = True
    return pg


def ascii(s):
    return (ASCII, s.encode() + b"\0")


def tiffs():
    s = {}
    for kind in SAMPLES:
        s[f"le_{kind}"] = build([page(5, 3, kind, "<", seed=i) for i in range(2)])
    s["be_u16"] = build([page(5, 3, "u16", ">", seed=i) for i in range(2)], bo=">")
    s["be_f32"] = build([page(4, 4, "f32", ">")], bo=">")
    s["big_le_u16"] = build([page(5, 3, "u16", "<", big=True, seed=i) for i in range(3)], big=True)
    s["big_be_i16"] = build([page(5, 3, "i16", ">", big=True)], big=True, bo=">")
    s["strips_u16"] = build([page(6, 5, "u16", rows_per_strip=2, seed=i) for i in range(2)])
    s["strips_scattered_be_u16"] = build([page(6, 5, "u16", ">", rows_per_strip=2, scatter=True)], bo=">")
    for comp, name in [(8, "deflate"), (5, "lzw"), (32773, "packbits")]:
        s[f"{name}_u16"] = build([page(8, 6, "u16", compression=comp, rows_per_strip=3, seed=i) for i in range(2)])
    s["deflate_pred_u16"] = build([page(8, 4, "u16", compression=8, predictor=2, seed=i) for i in range(2)])
    s["lzw_pred_u8"] = build([page(8, 4, "u8", compression=5, predictor=2)])
    s["big_deflate_f32"] = build([page(6, 4, "f32", big=True, compression=8)], big=True)
    s["tiled_u16"] = build([page(20, 18, "u16", tile=(16, 16), seed=i) for i in range(2)])
    s["tiled_deflate_u16"] = build([page(20, 18, "u16", tile=(16, 16), compression=8)])
    s["big_tiled_packbits_u8"] = build([page(17, 17, "u8", tile=(16, 16), compression=32773)], big=True)
    mixed = [page(5, 3, "u16"), page(5, 3, "u16", compression=8, seed=1)]
    s["mixed_raw_deflate"] = build(mixed)
    s["mixed_sizes"] = build([page(5, 3, "u16"), page(4, 3, "u16")])
    thumb = page(2, 2, "u8", extra={254: (LONG, [1])})
    s["thumbnail"] = build([page(5, 3, "u16"), thumb, page(5, 3, "u16", seed=1)])
    ij = "ImageJ=1.54f\nimages=4\nchannels=2\nslices=2\nframes=1\nhyperstack=true\nunit=micron\nspacing=0.5\n"
    s["imagej_hyperstack"] = build([page(4, 3, "u16", seed=i, extra={270: ascii(ij)} if i == 0 else None)
                                    for i in range(4)])
    # ImageJ ">4 GB" layout: one IFD, frames back to back after the first.
    frames = b"".join(pixels(4, 3, "u16", "<", i) for i in range(3))
    big_ij = page(4, 3, "u16", extra={270: ascii("ImageJ=1.54f\nimages=3\nframes=3\n"),
                                    282: (RATIONAL, [(10, 1)]), 283: (RATIONAL, [(10, 1)])})
    big_ij["chunks"] = [frames]
    big_ij["tags"][279] = (LONG, [24])
    s["imagej_big"] = build([big_ij])
    ome = ('<?xml version="1.0"?><OME xmlns="http://www.openmicroscopy.org/Schemas/OME/2016-06">'
           '<Image ID="Image:0"><Pixels DimensionOrder="XYCZT" SizeX="4" SizeY="3" SizeC="1" SizeZ="1" '
           'SizeT="2" PhysicalSizeX="0.108" PhysicalSizeXUnit="µm" PhysicalSizeY="0.108" Type="uint16">'
           '<Plane TheT="0" ExposureTime="20" ExposureTimeUnit="ms"/></Pixels></Image></OME>')
    s["ome"] = build([page(4, 3, "u16", seed=i, extra={270: ascii(ome)} if i == 0 else None) for i in range(2)])
    mm = '{"PixelSizeUm": 0.16, "Exposure-ms": 30.0, "ROI": "100-200-4-3", "Camera-Binning": "1"}'
    s["micromanager"] = build([page(4, 3, "u16", extra={51123: ascii(mm)})])
    # Broken files.
    good = s["le_u16"]
    s["truncated_half"] = good[: len(good) // 2]
    s["truncated_header"] = good[:6]
    s["truncated_big"] = s["big_le_u16"][:40]
    s["ifd_past_end"] = build([page(5, 3, "u16")], next_override=1 << 30)
    s["ifd_loop"] = build([page(5, 3, "u16"), page(5, 3, "u16", seed=1)], next_override="loop")
    s["first_ifd_past_end"] = build([page(5, 3, "u16")], first_ifd=100000)
    lying = page(5, 3, "u16")
    lying["tags"][279] = (LONG, [2])
    s["strip_count_short"] = build([lying])
    lying = page(5, 3, "u16")
    lying["tags"][273] = (LONG, [1 << 31])
    s["strip_offset_past_end"] = build([lying])
    huge = page(5, 3, "u16", compression=8)
    huge["tags"][256] = (LONG, [1 << 14])
    huge["tags"][257] = (LONG, [1 << 14])
    s["deflate_lying_size"] = build([huge])
    huge = page(5, 3, "u16")
    huge["tags"][256] = (LONG, [1 << 20])
    huge["tags"][257] = (LONG, [1 << 20])
    s["absurd_size"] = build([huge])
    many = page(5, 3, "u16", rows_per_strip=1)
    many["tags"][273] = (LONG, [8] * 1000)
    s["many_offsets"] = build([many])
    ij_lie = page(4, 3, "u16", extra={270: ascii("ImageJ=1.54f\nimages=100000000\n")})
    s["imagej_lying_images"] = build([ij_lie])
    rgb = page(4, 3, "u8", extra={277: (SHORT, [3]), 262: (SHORT, [2])})
    s["rgb"] = build([rgb])
    return s


def texts():
    return {
        "imagej": b"ImageJ=1.54f\nimages=6\nchannels=2\nslices=3\nframes=1\nunit=micron\nspacing=0.25\nfinterval=0.02\n",
        "ome": ('<OME><Image><Pixels DimensionOrder="XYZCT" SizeC="2" SizeZ="3" SizeT="4" '
                'PhysicalSizeX="108" PhysicalSizeXUnit="nm" PhysicalSizeY="0.11"><Plane ExposureTime="0.03" '
                'ExposureTimeUnit="s" PositionX="1"/></Pixels></Image></OME>').encode(),
        "mm": b'{"Summary":{"PixelSize_um":0.1},"PixelSizeUm":0.108,"Exposure-ms":50,"ROI":"0-0-512-512",'
              b'"ROI-X-start":"12","ROI-Y-start":"34"}',
    }


def f32_base64(vals):
    import base64
    return base64.b64encode(struct.pack("<" + "f" * len(vals), *vals)).decode()


def psf_files():
    astig = """format = "smlm-psf"
version = 2
model = "astigmatic"
pixel_size_nm = 100.0
z_range_nm = [-400.0, 400.0]

[astigmatic.x]
sigma0_px = 1.2
c_nm = -200.0
d_nm = 400.0
a = 0.1
b = 0.05

[astigmatic.y]
sigma0_px = 1.3
c_nm = 200.0
d_nm = 410.0
"""
    n = 5 * 5 * 4
    spline = f"""format = "smlm-psf"
version = 2
model = "spline"
pixel_size_nm = 100.0
z_range_nm = [-100.0, 100.0]

[spline]
nx = 5
ny = 5
nz = 4
z0_nm = -150.0
z_step_nm = 100.0
encoding = "f32-le-base64"
samples = "{f32_base64([0.01 * (i % 17) for i in range(n)])}"

[calibration]
beads_used = 7
beads_rejected = 1
spline_residual_rms = 0.02
source = "beads.tif"
"""
    v1 = astig.replace("version = 2", "version = 1") + 'notes = "v1"\n'
    return {"astig": astig.encode(), "spline": spline.encode(), "v1": v1.encode(),
            "bad_b64": spline.replace('samples = "', 'samples = "@@').encode()}


def split_files():
    good = """format = "smlm-split"
version = 1
layout = "left-right"
frame_px = [64, 32]
pixel_size_nm = 100.0
a = [[1.001, 0.002], [-0.002, 0.999]]
t = [0.5, -0.25]
residual_rms_nm = 4.5
pairs = 12
rejected = 1
"""
    return {"left_right": good.encode(),
            "top_bottom": good.replace("left-right", "top-bottom").replace("[64, 32]", "[32, 64]").encode(),
            "singular": good.replace("[[1.001, 0.002], [-0.002, 0.999]]", "[[1.0, 2.0], [2.0, 4.0]]").encode()}


def csv_files():
    loc = ('"id","frame","x [nm]","y [nm]","sigma [nm]","intensity [photon]","offset [photon]","bkgstd [photon]",'
           '"uncertainty_xy [nm]","converged"\n1,1,100.5,200.25,130,1500,10,3.2,12.5,1\n'
           '2,3,NaN,Infinity,-Infinity,1e3,0,0,0,0\n')
    truth = '"frame","x [nm]","y [nm]","z [nm]","photons","background"\n1,10,20,-100,2000,12\n2,11.5,19,NaN,1500,10\n'
    return {"loc_thunderstorm": loc.encode(), "truth_3d": truth.encode(),
            "bom_quoted": ('\ufeff"frame", "x [nm]" ,"y [nm]",status,saturated_px,group_size\r\n'
                           '"2", 1.0 ,"3",7,2,4\r\n').encode(),
            "record_yaml": b"Pixelsize: 108.0\nWidth: 64\nHeight: 32\nFrames: 100\n"}


def main():
    root = sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.path.dirname(__file__), "corpus")
    for target, files in [("tiff", tiffs()), ("ome", texts()), ("psf_file", psf_files()),
                          ("split_file", split_files()), ("table_csv", csv_files())]:
        d = os.path.join(root, target)
        os.makedirs(d, exist_ok=True)
        for name, data in files.items():
            with open(os.path.join(d, f"seed_{name}"), "wb") as f:
                f.write(data)
    # map TIFFs for the camera target: camera.toml text, 0, flags, map
    d = os.path.join(root, "camera")
    os.makedirs(d, exist_ok=True)
    f32map = build([page(4, 3, "f32")])
    u8map = build([page(4, 3, "u8")])
    toml = b"gain = 0.5\noffset = 100.0\nread_noise = 1.5\nwidth = 4\nheight = 3\nsaturation = 65535.0\n"
    for name, data in {
        "uniform": toml,
        "uniform_nosize": b"gain = 2.0\noffset = 100\nread_noise = 1.6\n",
        "maps": toml + b"\0" + bytes([0b0011]) + f32map,
        "maps_flat_blemish": toml + b"\0" + bytes([0b1111]) + f32map,
        "blemish_u8": toml + b"\0" + bytes([0b1000]) + u8map,
        "bad_toml": b"gain = \n[[x]\n",
    }.items():
        with open(os.path.join(d, f"seed_{name}"), "wb") as f:
            f.write(data)


if __name__ == "__main__":
    main()
