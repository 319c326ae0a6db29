description: >-
  The free arm is held still by a hand from 30 s to 35 s, then released. The paper reports that a new
  mode appears after the release.
duration_s: 70
schedule:
  - {action: grab, at: 30}
  - {action: release, at: 35}
measure: {changed_at: 35}
control: stop-release-not-held
