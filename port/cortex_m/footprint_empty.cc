// The baseline of the footprint image: start-up and nothing else.
int main() { return 0; }
