# The reference testbed with the D500B rotate axis configured multi-turn on the controller (pulse soft limit
# about +-1e8 pulses = +-72,600 deg), as continuous (helical) printing needs: the part turns under the torch.
extends: rpi_testbed.yaml
name: rpi_scan_n_print_testbed_multiturn
groups:
  - name: S1
    joints:
      - {name: rotate, lower_deg: -72000, upper_deg: 72000}
