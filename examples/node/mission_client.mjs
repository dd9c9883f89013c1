// A second-language client of tagrl's gRPC MissionService (services/proto/tagrl/v1/tagrl.proto):
// start a mission from its file, fly it by reporting the waypoints the server answers (as a
// UAV that flew them would), end it, and print one JSON line.
//
//   npm ci --prefix examples/node
//   node examples/node/mission_client.mjs ADDRESS MISSION.yaml [TOKEN]
import { readFileSync } from 'node:fs';
import { dirname, join } from 'node:path';
import { fileURLToPath } from 'node:url';
import grpc from '@grpc/grpc-js';
import protoLoader from '@grpc/proto-loader';

const [address, missionPath, token] = process.argv.slice(2);
if (!address || !missionPath) {
  console.error('usage: node mission_client.mjs ADDRESS MISSION.yaml [TOKEN]');
  process.exit(2);
}
const repo = join(dirname(fileURLToPath(import.meta.url)), '..', '..');
const definition = protoLoader.loadSync('services/proto/tagrl/v1/tagrl.proto', {
  includeDirs: [repo], keepCase: true, longs: Number, defaults: true,
});
const tagrl = grpc.loadPackageDefinition(definition).tagrl.v1;
const client = new tagrl.MissionService(address, grpc.credentials.createInsecure());
const metadata = new grpc.Metadata();
if (token) metadata.add('authorization', `Bearer ${token}`);

function call(method, request) {
  return new Promise((resolve, reject) => {
    client[method](request, metadata, { deadline: Date.now() + 30_000 },
      (error, reply) => (error ? reject(error) : resolve(reply)));
  });
}

try {
  let step = await call('StartMission', {
    mission_yaml: readFileSync(missionPath, 'utf8'), greedy: true,
  });
  const pods = [step.pod];
  while (!step.done) {
    step = await call('Step', { session_id: step.session_id, uavs: step.waypoints });
    pods.push(step.pod);
  }
  const end = await call('EndMission', { session_id: step.session_id });
  console.log(JSON.stringify({ steps: end.step, pod: end.pod, pods, found: step.found }));
} catch (error) {
  console.error(`mission_client: ${error.code} ${error.details ?? error.message}`);
  process.exitCode = 1;
} finally {
  client.close();
}
