// Pure helpers of the staff page (unit-tested with node).

/** {label, points: [[round index, success rate]]} per lineage, rounds without evaluation skipped. */
export function successSeries(lineages, roundsByLineage) {
  return lineages.map((lineage) => {
    const rounds = [...(roundsByLineage[lineage.id] || [])].sort((a, b) => a.index - b.index);
    const points = rounds
      .filter((r) => r.evaluation && Number.isFinite(r.evaluation.success_rate))
      .map((r) => [r.index, r.evaluation.success_rate]);
    const target = lineage.training_target && lineage.training_target !== "blended" ? ` (${lineage.training_target})` : "";
    return { label: `${lineage.mode}${target}`, points };
  });
}

/** The absolute operator URL for a link path the API returned (e.g. "/?token=..."). */
export function absoluteLink(link, origin) {
  return new URL(link, origin).toString();
}

/** A short "in 42 min" / "expired" text for an ISO timestamp. */
export function expiresText(iso, nowMs) {
  const ms = Date.parse(iso.endsWith("Z") || /[+-]\d\d:\d\d$/.test(iso) ? iso : `${iso}Z`) - nowMs;
  if (!Number.isFinite(ms)) return "?";
  if (ms <= 0) return "expired";
  const min = Math.round(ms / 60000);
  return min < 90 ? `in ${min} min` : `in ${(min / 60).toFixed(1)} h`;
}
