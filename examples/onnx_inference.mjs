#!/usr/bin/env node
// Translate integral images with an exported lftorch model in JavaScript: onnxruntime-node, or onnxruntime-web's
// WebAssembly build run in node (--backend web) — no Python.
//
//   npm install --prefix examples --ignore-scripts   # examples/package.json; the CPU binding is in the tarball
//   node examples/onnx_inference.mjs MODEL.onnx IN.f32 OUT.f32 [--dz 1.0 | --dz 0.5,1.0,...] [--backend node|web]
//                                    [--threads N] [--time ROUNDS]
//
// IN.f32 holds raw little-endian float32 integral images of the model's source frame, (B, C, H, W) with B from
// the file's size; OUT.f32 gets the output (B, C, H', W') the same way (written to a temporary, then renamed).
// The frames come from the model's metadata (lftorch.src / lftorch.dst); --dz defaults to dst.z - src.z, one value
// for every sample or one per sample, each finite and inside the model's lftorch.dz_range where it has one. The
// last line printed is a JSON summary (shapes, Δz, load and run milliseconds).
// (--ignore-scripts: onnxruntime-node's install script only fetches CUDA libraries, which a CPU run never loads.)

import { readFileSync, renameSync, rmSync, writeFileSync } from "node:fs";
import { performance } from "node:perf_hooks";

/** The metadata_props of an ONNX ModelProto (field 14: StringStringEntryProto {1: key, 2: value}), read from its
 * protobuf bytes: onnxruntime's JavaScript API does not expose a model's custom metadata. */
export function onnxMetadata(bytes) {
  let pos = 0;
  const varint = (end) => {
    let value = 0n;
    for (let shift = 0n; pos < end; shift += 7n) {
      const byte = bytes[pos++];
      value |= BigInt(byte & 0x7f) << shift;
      if (byte < 0x80) return Number(value);
    }
    throw new Error("truncated varint: not an ONNX model");
  };
  const fields = (end, visit) => {
    while (pos < end) {
      const tag = varint(end), field = tag >> 3, wire = tag & 7;
      if (wire === 0) varint(end);
      else if (wire === 1) pos += 8;
      else if (wire === 5) pos += 4;
      else if (wire === 2) {
        const length = varint(end), start = pos;
        pos += length;
        if (pos > end) throw new Error("truncated field: not an ONNX model");
        visit(field, start, pos);
      } else throw new Error(`protobuf wire type ${wire}: not an ONNX model`);
    }
  };
  const text = (start, end) => new TextDecoder().decode(bytes.subarray(start, end));
  const metadata = {};
  fields(bytes.length, (field, start, end) => {
    if (field !== 14) return;
    const entry = {};
    const resume = pos;
    pos = start;
    fields(end, (f, s, e) => { entry[f] = text(s, e); });
    pos = resume;
    if (entry[1] !== undefined) metadata[entry[1]] = entry[2] ?? "";
  });
  return metadata;
}

function parseArguments(argv) {
  const options = { backend: "node", threads: 1, time: 0, dz: null };
  const positional = [];
  for (let k = 0; k < argv.length; k++) {
    const name = argv[k];
    if (!name.startsWith("--")) { positional.push(name); continue; }
    const value = argv[++k];
    if (value === undefined) fail(`${name} needs a value`);
    if (name === "--dz") options.dz = value.split(",").map(Number);
    else if (name === "--backend") options.backend = value;
    else if (name === "--threads") options.threads = Number(value);
    else if (name === "--time") options.time = Number(value);
    else fail(`unknown option ${name}`);
  }
  if (positional.length !== 3) fail("usage: node onnx_inference.mjs MODEL.onnx IN.f32 OUT.f32 [--dz DZ[,DZ...]] "
                                    + "[--backend node|web] [--threads N] [--time ROUNDS]");
  if (!["node", "web"].includes(options.backend)) fail(`--backend must be node or web, got ${options.backend}`);
  if (!(Number.isInteger(options.threads) && options.threads >= 1)) fail(`--threads must be >= 1`);
  return { model: positional[0], input: positional[1], output: positional[2], ...options };
}

function fail(message) {
  console.error(message);
  process.exit(1);
}

/** Δz per sample for a batch of `batch`: one value repeated, or one per sample; each finite and in `range`. */
export function dzPerSample(values, batch, fallback, range) {
  values = values ?? [fallback];
  if (values.length !== 1 && values.length !== batch)
    throw new Error(`--dz has ${values.length} values for a batch of ${batch} light fields (give 1 or ${batch})`);
  const dz = values.length === 1 ? new Array(batch).fill(values[0]) : values;
  for (const value of dz) {
    if (!Number.isFinite(value))
      throw new Error(`--dz must be finite, got ${value} (the graph would return 0 for every ray)`);
    if (range && !(value >= range[0] && value <= range[1]))
      throw new Error(`--dz ${value} is outside the model's dz_range [${range}]: it reads only the rows that range `
                      + "needs (its output would be NaN)");
  }
  return Float32Array.from(dz);
}

async function main() {
  const args = parseArguments(process.argv.slice(2));
  const ort = await import(args.backend === "web" ? "onnxruntime-web" : "onnxruntime-node");
  if (args.backend === "web") ort.env.wasm.numThreads = args.threads;  // its threads are workers; 1: none
  const bytes = readFileSync(args.model);
  let metadata;
  try { metadata = onnxMetadata(bytes); } catch (error) { fail(`${args.model}: ${error.message}`); }
  if (!("lftorch.src" in metadata))
    fail(`${args.model}: no lftorch.src in the model's metadata: not exported by lftorch`);
  const src = JSON.parse(metadata["lftorch.src"]), dst = JSON.parse(metadata["lftorch.dst"]);
  const range = metadata["lftorch.dz_range"] ? JSON.parse(metadata["lftorch.dz_range"]) : null;
  if ((metadata["lftorch.precision"] ?? "float32") !== "float32")
    fail(`${args.model}: a ${metadata["lftorch.precision"]} model; this example feeds float32`);

  const start = performance.now();
  const session = await ort.InferenceSession.create(bytes, {
    executionProviders: [args.backend === "web" ? "wasm" : "cpu"], intraOpNumThreads: args.threads,
    interOpNumThreads: 1 });
  const loadMs = performance.now() - start;
  const [, channels, height, width] = session.inputMetadata?.[0]?.shape ?? [];
  const expected = [src.hogels[1] * src.directions[1], src.hogels[0] * src.directions[0]];
  if (height !== expected[0] || width !== expected[1])
    fail(`${args.model}: its lf input is ${height}×${width}, its source frame ${expected[0]}×${expected[1]}`);

  const raw = readFileSync(args.input);
  const sample = channels * height * width;
  if (raw.length === 0 || raw.length % (4 * sample) !== 0)
    fail(`${args.input}: ${raw.length} bytes is not a whole number of float32 (${channels}, ${height}, ${width}) `
         + "integral images of the model's source frame");
  const batch = raw.length / (4 * sample);
  let dz;
  try { dz = dzPerSample(args.dz, batch, dst.z - src.z, range); } catch (error) { fail(error.message); }
  const lf = new Float32Array(raw.buffer.slice(raw.byteOffset, raw.byteOffset + raw.length));
  const feed = { lf: new ort.Tensor("float32", lf, [batch, channels, height, width]),
                 dz: new ort.Tensor("float32", dz, [batch]) };

  let out = (await session.run(feed)).out;
  let runMs = Infinity;
  for (let round = 0; round < args.time; round++) {  // minimum of rounds, after the run above as a warm-up
    const t = performance.now();
    out = (await session.run(feed)).out;
    runMs = Math.min(runMs, performance.now() - t);
  }
  const tmp = `${args.output}.tmp`;
  try {
    writeFileSync(tmp, Buffer.from(out.data.buffer, out.data.byteOffset, out.data.byteLength));
    renameSync(tmp, args.output);
  } catch (error) {
    rmSync(tmp, { force: true });
    fail(`${args.output}: cannot write: ${error.message}`);
  }
  console.log(JSON.stringify({ backend: args.backend, input: [batch, channels, height, width], output: out.dims,
                               dz: Array.from(dz), load_ms: loadMs, run_ms: args.time ? runMs : null }));
}

if (import.meta.url === `file://${process.argv[1]}`) {
  main().catch((error) => fail(`onnx_inference.mjs: ${error.message ?? error}`));
}
