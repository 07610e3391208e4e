// The learned 2D landmarks (BlazePose, tracks.json's landmarks_px) drawn over a camera view:
// each person's landmarks in his colour, the limbs as lines between visible landmarks.

// BlazePose's 33-landmark topology: pairs of landmark indices joined by a line.
const CONNECTIONS = [
  [11, 12], [11, 23], [12, 24], [23, 24], // torso
  [11, 13], [13, 15], [12, 14], [14, 16], // arms
  [15, 17], [15, 19], [15, 21], [17, 19], [16, 18], [16, 20], [16, 22], [18, 20], // hands
  [23, 25], [25, 27], [24, 26], [26, 28], // legs
  [27, 29], [29, 31], [27, 31], [28, 30], [30, 32], [28, 32], // feet
  [0, 1], [1, 2], [2, 3], [3, 7], [0, 4], [4, 5], [5, 6], [6, 8], [9, 10], // face
];
const MIN_VISIBILITY = 0.5; // landmarks less visible are not drawn (the tracker's default)
const RADIUS_PX = 3;

// Draws on `canvas` (stage-sized) the landmarks of `frame` (a tracks.json frame) in camera
// `cam` (calibration entry: width, height in image pixels); `colorOf(pid)` gives a person's
// colour, `shown(pid)` whether he is shown. Returns how many landmarks were drawn.
export function drawLandmarks(canvas, frame, cam, colorOf, shown) {
  const ctx = canvas.getContext('2d');
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (!frame || !cam) return 0;
  const sx = canvas.width / cam.width, sy = canvas.height / cam.height;
  let drawn = 0;
  for (const [pid, person] of Object.entries(frame.persons)) {
    const marks = person.landmarks_px?.[cam.name];
    if (!marks || !shown(pid)) continue;
    const visible = (k) => marks[k] && marks[k][2] >= MIN_VISIBILITY;
    ctx.strokeStyle = ctx.fillStyle = colorOf(pid);
    ctx.lineWidth = 2;
    ctx.beginPath();
    for (const [a, b] of CONNECTIONS) {
      if (!visible(a) || !visible(b)) continue;
      ctx.moveTo(marks[a][0] * sx, marks[a][1] * sy);
      ctx.lineTo(marks[b][0] * sx, marks[b][1] * sy);
    }
    ctx.stroke();
    marks.forEach((m, k) => {
      if (!visible(k)) return;
      ctx.beginPath();
      ctx.arc(m[0] * sx, m[1] * sy, RADIUS_PX, 0, 2 * Math.PI);
      ctx.fill();
      drawn += 1;
    });
  }
  return drawn;
}
