description: >-
  "Bottle swing": a 0.3 kg weight on a 35 cm string hung from the tip (pendulum 0.84 Hz). The paper
  reports a circular pendulum mode emerging from small excitations, with one dominant complex
  eigenvalue pair; at 90 s the string is shortened to 18 cm (1.17 Hz) and a different coordination forms.
duration_s: 150
load: {type: pendulum, mass_kg: 0.3, length_m: 0.35}
schedule:
  - {action: string_length, at: 90, length_m: 0.18, ramp_s: 2}
measure: {changed_at: 90}
control: pendulum-no-weight
