// Decoding of the API's base64 .npy maps (EncodedMap: dtype, shape, npy_b64) into typed
// arrays, so the console draws the exact float values the API returned.

const TYPES = { "<f4": Float32Array, "<f8": Float64Array, "|b1": Uint8Array, "|u1": Uint8Array };

function bytesOf(b64) {
  const bin = atob(b64);
  const out = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
  return out;
}

/** {data: TypedArray, height, width, bytes} of an EncodedMap (2-D, C order). */
export function decodeMap(encoded) {
  const bytes = bytesOf(encoded.npy_b64);
  const view = new DataView(bytes.buffer);
  const major = bytes[6];
  const headerLen = major === 1 ? view.getUint16(8, true) : view.getUint32(8, true);
  const start = (major === 1 ? 10 : 12) + headerLen;
  const header = new TextDecoder().decode(bytes.slice(major === 1 ? 10 : 12, start));
  const descr = /'descr':\s*'([^']+)'/.exec(header)[1];
  const Type = TYPES[descr];
  if (!Type) throw new Error(`unsupported .npy dtype ${descr}`);
  const data = new Type(bytes.buffer.slice(start));
  const [height, width] = encoded.shape;
  return { data, height, width, bytes };
}
