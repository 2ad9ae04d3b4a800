// Harness self-test: a fault on the target must end the run non-zero.
int main() {
  __builtin_trap();  // an undefined instruction: UsageFault
}
